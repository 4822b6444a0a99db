"""A 24-joint SMPL-style kinematic skeleton: joint names, tree, rest offsets, limits and FK.

Everything here is written from scratch for this project. The joint names and the parent
indices follow the public SMPL layout (so that 72-dim axis-angle poses from SMPL-based datasets
can be read as-is), but the rest-pose offsets and joint limits are our own approximate numbers for
a generic ~1.7 m person, *not* taken from any licensed body model. They are good enough to turn
axis-angle poses into plausible 3D joint positions for metrics and sanity checks; they are not a
body model and carry no shape space.

Frame conventions (SMPL's canonical frame): ``y`` up, ``x`` towards the body's left, ``z``
forwards; the pelvis sits at the origin and there is no global translation.

Layouts:

* A pose is ``(..., 72)``: 24 joints x 3 axis-angle components, joint 0 the global root
  orientation, joint ``j`` rotating its children relative to its parent's frame.
* Joint positions are ``(..., 24, 3)`` in metres, root at the origin.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "BABEL_INDEX_USED",
    "HUMANACT12_DIMS",
    "JOINT_LIMITS",
    "NUM_JOINTS",
    "POSE_DIMS",
    "REST_OFFSETS",
    "SMPL_JOINT_NAMES",
    "SMPL_PARENTS",
    "axis_angle_to_matrix",
    "bone_lengths",
    "forward_kinematics",
]

SMPL_JOINT_NAMES: tuple[str, ...] = (
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hand",
    "right_hand",
)
"""The 24 SMPL body joints in the standard SMPL order."""

SMPL_PARENTS: tuple[int, ...] = (
    -1,  # pelvis (root)
    0,  # left_hip <- pelvis
    0,  # right_hip <- pelvis
    0,  # spine1 <- pelvis
    1,  # left_knee <- left_hip
    2,  # right_knee <- right_hip
    3,  # spine2 <- spine1
    4,  # left_ankle <- left_knee
    5,  # right_ankle <- right_knee
    6,  # spine3 <- spine2
    7,  # left_foot <- left_ankle
    8,  # right_foot <- right_ankle
    9,  # neck <- spine3
    9,  # left_collar <- spine3
    9,  # right_collar <- spine3
    12,  # head <- neck
    13,  # left_shoulder <- left_collar
    14,  # right_shoulder <- right_collar
    16,  # left_elbow <- left_shoulder
    17,  # right_elbow <- right_shoulder
    18,  # left_wrist <- left_elbow
    19,  # right_wrist <- right_elbow
    20,  # left_hand <- left_wrist
    21,  # right_hand <- right_wrist
)
"""Parent index of each joint in the SMPL kinematic tree (``-1`` for the root).

The order is topological: every parent index is smaller than its child's index, so a single
forward pass over the joints visits each parent before its children.
"""

NUM_JOINTS: int = len(SMPL_JOINT_NAMES)
"""Number of skeleton joints (24)."""

POSE_DIMS: int = 3 * NUM_JOINTS
"""Dimension of one axis-angle pose vector (72)."""

BABEL_INDEX_USED: tuple[int, ...] = tuple(range(30)) + tuple(range(36, 66))
"""The 60 of the 156 SMPL-H pose dims that the official BABEL pipeline keeps.

SMPL-H poses are 52 joints x 3 (body joints 0-21, then 2 x 15 hand joints). The official WAT code
for BABEL keeps dims ``0..29`` and ``36..65``, i.e. joints 0-9 (pelvis to spine3 and the feet) and
joints 12-21 (neck to wrists), dropping the two foot (toe) joints 10, 11 and every hand joint.
"""

HUMANACT12_DIMS: int = 66
"""Pose dims used for HumanAct12: the first 22 SMPL joints x 3 (the two hand joints 22, 23 dropped)."""


def _mirror_index(j: int) -> int:
    """Index of the left/right mirror joint of ``j`` (``j`` itself for midline joints)."""
    name = SMPL_JOINT_NAMES[j]
    if name.startswith("left_"):
        return SMPL_JOINT_NAMES.index("right_" + name[len("left_") :])
    if name.startswith("right_"):
        return SMPL_JOINT_NAMES.index("left_" + name[len("right_") :])
    return j


# Our own approximate offsets (metres) for the midline and the *left* side; the right side is the
# left side mirrored through the sagittal (x = 0) plane. Proportions: pelvis ~0.95 m above the
# ground, head joint ~1.55 m (top of the head ~1.7 m), arm span ~1.7 m.
_MIDLINE_AND_LEFT_OFFSETS: dict[str, tuple[float, float, float]] = {
    "pelvis": (0.0, 0.0, 0.0),
    "left_hip": (0.06, -0.09, 0.0),
    "spine1": (0.0, 0.11, -0.02),
    "left_knee": (0.04, -0.38, 0.0),
    "spine2": (0.0, 0.13, 0.0),
    "left_ankle": (-0.01, -0.40, -0.04),
    "spine3": (0.0, 0.05, 0.02),
    "left_foot": (0.02, -0.05, 0.12),
    "neck": (0.0, 0.21, -0.03),
    "left_collar": (0.07, 0.12, -0.01),
    "head": (0.0, 0.09, 0.05),
    "left_shoulder": (0.11, 0.04, -0.01),
    "left_elbow": (0.26, -0.01, -0.02),
    "left_wrist": (0.25, 0.01, 0.0),
    "left_hand": (0.08, -0.01, -0.01),
}


def _build_rest_offsets() -> np.ndarray:
    """Assemble the ``(24, 3)`` offset table from the midline/left values by mirroring."""
    out = np.zeros((NUM_JOINTS, 3), dtype=np.float64)
    for j, name in enumerate(SMPL_JOINT_NAMES):
        if name in _MIDLINE_AND_LEFT_OFFSETS:
            out[j] = _MIDLINE_AND_LEFT_OFFSETS[name]
        else:
            x, y, z = _MIDLINE_AND_LEFT_OFFSETS[SMPL_JOINT_NAMES[_mirror_index(j)]]
            out[j] = (-x, y, z)
    return out


REST_OFFSETS: np.ndarray = _build_rest_offsets()
"""``(24, 3)`` float64 rest-pose (T-pose) offset of each joint from its parent, in metres.

Row 0 (the pelvis) is zero. Frame: ``y`` up, ``x`` to the body's left, ``z`` forwards. These are
our own rough, left/right-symmetric numbers for a generic ~1.7 m adult in a T-pose (arms along
``+-x``, legs straight down); they are approximate and are not derived from any body model.
"""
REST_OFFSETS.setflags(write=False)


# Approximate per-component axis-angle ranges (radians, [low, high]) for the midline and the left
# side. The right side is the mirror image: under the reflection x -> -x a rotation vector
# (a_x, a_y, a_z) becomes (a_x, -a_y, -a_z), so the x range is kept and the y, z ranges negate.
# Sign notes, in the rest frame: +x rotation swings a downward bone backwards (knee flexion is
# +x, hip flexion -x) and an upward bone forwards (spine/neck flexion is +x); for the left arm
# (along +x) a -y rotation swings it forwards (left elbow flexion is -y) and +z raises it.
_MIDLINE_AND_LEFT_LIMITS: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    "pelvis": ((-3.2, 3.2), (-3.2, 3.2), (-3.2, 3.2)),
    "left_hip": ((-2.4, 0.8), (-0.9, 0.9), (-0.6, 1.4)),
    "spine1": ((-0.5, 0.9), (-0.6, 0.6), (-0.5, 0.5)),
    "left_knee": ((-0.1, 2.6), (-0.5, 0.5), (-0.3, 0.3)),
    "spine2": ((-0.4, 0.6), (-0.5, 0.5), (-0.4, 0.4)),
    "left_ankle": ((-0.8, 0.9), (-0.6, 0.6), (-0.5, 0.5)),
    "spine3": ((-0.4, 0.6), (-0.5, 0.5), (-0.4, 0.4)),
    "left_foot": ((-0.6, 0.6), (-0.3, 0.3), (-0.3, 0.3)),
    "neck": ((-0.7, 0.9), (-1.0, 1.0), (-0.6, 0.6)),
    "left_collar": ((-0.5, 0.5), (-0.5, 0.5), (-0.4, 0.6)),
    "head": ((-0.5, 0.6), (-0.8, 0.8), (-0.5, 0.5)),
    "left_shoulder": ((-1.5, 1.5), (-2.0, 1.0), (-1.6, 1.6)),
    "left_elbow": ((-1.0, 1.0), (-2.7, 0.1), (-0.4, 0.4)),
    "left_wrist": ((-1.2, 1.2), (-0.9, 0.9), (-1.2, 1.2)),
    "left_hand": ((-0.5, 0.5), (-0.5, 0.5), (-0.5, 0.5)),
}


def _build_joint_limits() -> np.ndarray:
    """Assemble the ``(24, 3, 2)`` limit table from the midline/left values by mirroring."""
    out = np.zeros((NUM_JOINTS, 3, 2), dtype=np.float64)
    for j, name in enumerate(SMPL_JOINT_NAMES):
        if name in _MIDLINE_AND_LEFT_LIMITS:
            out[j] = _MIDLINE_AND_LEFT_LIMITS[name]
        else:
            src = np.asarray(_MIDLINE_AND_LEFT_LIMITS[SMPL_JOINT_NAMES[_mirror_index(j)]], dtype=np.float64)
            out[j, 0] = src[0]
            out[j, 1:] = -src[1:, ::-1]
    return out


JOINT_LIMITS: np.ndarray = _build_joint_limits()
"""``(24, 3, 2)`` float64 approximate range of motion, ``[low, high]`` radians per axis-angle component.

Meant for a motion generator to clip (or sample within) joint angles so that motions stay human:
generous but one-sided where anatomy is (knees flex with ``+x`` only, elbows flex forwards only,
``-y`` on the left and ``+y`` on the right), moderate for the spine and neck, and effectively
unbounded (``+-3.2``) for the root orientation. Limits are left/right mirror images.

Component-wise bounds on an axis-angle vector are only an approximation of a joint's true range
of motion (which is a coupled region in rotation space, not a box); they are our own rough values,
fine for keeping synthetic motion plausible, not for biomechanics.
"""
JOINT_LIMITS.setflags(write=False)


def axis_angle_to_matrix(aa: Tensor) -> Tensor:
    """Convert axis-angle (rotation) vectors to rotation matrices with Rodrigues' formula.

    ``R = I + A(theta) K + B(theta) K^2`` with ``K`` the cross-product matrix of ``aa``,
    ``A = sin(theta) / theta`` and ``B = (1 - cos(theta)) / theta^2 = 2 sin^2(theta / 2) / theta^2``.
    Near zero angle ``A`` and ``B`` switch to their Taylor series, so both the values and the
    gradients are finite and accurate at and around ``aa = 0``.

    Args:
        aa: ``(..., 3)`` rotation vectors (axis times angle in radians). Floating dtypes keep their
            dtype; integer inputs are converted to the default float dtype.

    Returns:
        ``(..., 3, 3)`` rotation matrices, same dtype and device as ``aa`` (acting on column
        vectors: ``v' = R @ v``).

    Raises:
        ValueError: If the last dimension of ``aa`` is not 3.
    """
    if aa.shape[-1] != 3:
        raise ValueError(f"axis_angle_to_matrix expects (..., 3), got shape {tuple(aa.shape)}")
    if not aa.is_floating_point():
        aa = aa.to(torch.get_default_dtype())
    theta2 = (aa * aa).sum(dim=-1, keepdim=True)  # (..., 1)
    small = theta2 < 1e-6
    # Safe angle for the exact branch: never evaluate sqrt / division at (or near) zero, so the
    # unused branch of torch.where cannot produce NaN gradients.
    theta2_safe = torch.where(small, torch.ones_like(theta2), theta2)
    theta_safe = torch.sqrt(theta2_safe)
    a_exact = torch.sin(theta_safe) / theta_safe
    b_exact = 2.0 * torch.sin(0.5 * theta_safe) ** 2 / theta2_safe
    a_taylor = 1.0 - theta2 / 6.0 + theta2 * theta2 / 120.0
    b_taylor = 0.5 - theta2 / 24.0 + theta2 * theta2 / 720.0
    a = torch.where(small, a_taylor, a_exact)[..., None]  # (..., 1, 1)
    b = torch.where(small, b_taylor, b_exact)[..., None]

    x, y, z = aa.unbind(dim=-1)
    zero = torch.zeros_like(x)
    k = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(*aa.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=aa.dtype, device=aa.device)
    return eye + a * k + b * (k @ k)


def forward_kinematics(poses: Tensor, offsets: Tensor | None = None) -> Tensor:
    """Joint positions of the skeleton posed by axis-angle rotations (root at the origin).

    Joint ``j``'s global rotation is ``G_j = G_parent @ R(pose_j)`` (with ``G_root = R(pose_0)``)
    and its position is ``p_j = p_parent + G_parent @ offsets[j]``; the root stays at the origin.
    All leading dimensions are processed at once; the only loop is over the 24 joints.

    Args:
        poses: ``(..., 72)`` axis-angle poses, 24 joints x 3 in SMPL order, joint 0 the global
            root orientation.
        offsets: ``(24, 3)`` rest offsets of each joint from its parent, or any ``(..., 24, 3)``
            that broadcasts against the leading dims of ``poses`` (e.g. per-subject bone scales).
            Defaults to ``REST_OFFSETS`` in ``poses``' dtype and device.

    Returns:
        ``(..., 24, 3)`` joint positions in metres, in ``poses``' dtype (leading dims broadcast
        with those of ``offsets``).

    Raises:
        ValueError: If ``poses`` does not end in 72 or ``offsets`` does not end in ``(24, 3)``.
    """
    if poses.shape[-1] != POSE_DIMS:
        raise ValueError(f"forward_kinematics expects poses (..., {POSE_DIMS}), got {tuple(poses.shape)}")
    if not poses.is_floating_point():
        poses = poses.to(torch.get_default_dtype())
    if offsets is None:
        offsets = torch.as_tensor(REST_OFFSETS.copy(), dtype=poses.dtype, device=poses.device)
    else:
        offsets = offsets.to(dtype=poses.dtype, device=poses.device)
    if offsets.shape[-2:] != (NUM_JOINTS, 3):
        raise ValueError(f"offsets must end in ({NUM_JOINTS}, 3), got {tuple(offsets.shape)}")

    local = axis_angle_to_matrix(poses.reshape(*poses.shape[:-1], NUM_JOINTS, 3))  # (..., 24, 3, 3)
    batch_shape = torch.broadcast_shapes(poses.shape[:-1], offsets.shape[:-2])

    glob: list[Tensor] = [local[..., 0, :, :]]
    pos: list[Tensor] = [torch.zeros(*batch_shape, 3, dtype=poses.dtype, device=poses.device)]
    for j in range(1, NUM_JOINTS):
        p = SMPL_PARENTS[j]
        g_parent = glob[p]
        pos.append(pos[p] + (g_parent @ offsets[..., j, :, None])[..., 0])
        glob.append(g_parent @ local[..., j, :, :])
    return torch.stack(pos, dim=-2)


def bone_lengths(joints: Tensor) -> Tensor:
    """Length of every bone (non-root joint to its parent).

    Nothing in the pipeline calls it; it stays as the public check that joint positions respect the
    skeleton (rigid bones), which the tests apply to the forward kinematics.

    Args:
        joints: ``(..., 24, 3)`` joint positions.

    Returns:
        ``(..., 23)`` Euclidean distances ``|joints[j] - joints[parent(j)]|`` for ``j = 1..23``.

    Raises:
        ValueError: If ``joints`` does not end in ``(24, 3)``.
    """
    if joints.shape[-2:] != (NUM_JOINTS, 3):
        raise ValueError(f"bone_lengths expects joints (..., {NUM_JOINTS}, 3), got {tuple(joints.shape)}")
    parents = list(SMPL_PARENTS[1:])
    return torch.linalg.vector_norm(joints[..., 1:, :] - joints[..., parents, :], dim=-1)
