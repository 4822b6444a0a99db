"""Tests for ``wat.data.skeleton``: tree, constants, Rodrigues and forward kinematics."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from wat.data.skeleton import (
    BABEL_INDEX_USED,
    HUMANACT12_DIMS,
    JOINT_LIMITS,
    REST_OFFSETS,
    SMPL_JOINT_NAMES,
    SMPL_PARENTS,
    axis_angle_to_matrix,
    bone_lengths,
    forward_kinematics,
)

J = {name: i for i, name in enumerate(SMPL_JOINT_NAMES)}


def _random_poses(gen: torch.Generator, *shape: int, scale: float = 0.8) -> torch.Tensor:
    return scale * torch.randn(*shape, 72, generator=gen, dtype=torch.float64)


def _rest_positions_by_loop() -> np.ndarray:
    """Independent reference: walk up to the root summing offsets, one joint at a time."""
    out = np.zeros((24, 3))
    for j in range(24):
        k = j
        while k != -1:
            out[j] += REST_OFFSETS[k]
            k = SMPL_PARENTS[k]
    return out


# ----------------------------------------------------------------------------- tree and constants


def test_tree_is_valid_and_topological() -> None:
    assert len(SMPL_JOINT_NAMES) == 24
    assert len(SMPL_PARENTS) == 24
    assert len(set(SMPL_JOINT_NAMES)) == 24
    assert SMPL_PARENTS[0] == -1
    assert all(0 <= p < j for j, p in enumerate(SMPL_PARENTS) if j > 0)
    # A few spot checks of the standard SMPL tree.
    assert SMPL_PARENTS[J["left_knee"]] == J["left_hip"]
    assert SMPL_PARENTS[J["head"]] == J["neck"]
    assert SMPL_PARENTS[J["neck"]] == J["spine3"]
    assert SMPL_PARENTS[J["left_collar"]] == J["spine3"]
    assert SMPL_PARENTS[J["right_hand"]] == J["right_wrist"]
    assert SMPL_PARENTS == (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)
    assert SMPL_JOINT_NAMES[0] == "pelvis" and SMPL_JOINT_NAMES[-1] == "right_hand"


def test_dataset_layout_constants() -> None:
    assert len(BABEL_INDEX_USED) == 60
    assert len(set(BABEL_INDEX_USED)) == 60
    kept_joints = sorted({d // 3 for d in BABEL_INDEX_USED})
    assert kept_joints == list(range(10)) + list(range(12, 22))
    assert all(0 <= d < 156 for d in BABEL_INDEX_USED)
    assert HUMANACT12_DIMS == 66 == 22 * 3


def test_rest_offsets_are_human_and_symmetric() -> None:
    assert REST_OFFSETS.shape == (24, 3) and REST_OFFSETS.dtype == np.float64
    np.testing.assert_array_equal(REST_OFFSETS[0], 0.0)
    assert np.all(np.linalg.norm(REST_OFFSETS[1:], axis=1) > 0.02)
    rest = _rest_positions_by_loop()
    # y up, x to the body's left, z forward.
    assert rest[J["head"], 1] > 0.45 and rest[J["left_ankle"], 1] < -0.7
    assert rest[J["left_hip"], 0] > 0 > rest[J["right_hip"], 0]
    assert rest[J["left_wrist"], 0] > 0.5 > -0.5 > rest[J["right_wrist"], 0]
    assert rest[J["left_foot"], 2] > rest[J["left_ankle"], 2]  # toes point forwards
    height = rest[J["head"], 1] - rest[J["left_foot"], 1]
    assert 1.3 < height < 1.7  # head joint to toe joint of a ~1.7 m person
    # Left/right mirror symmetry through the x = 0 plane.
    for name, j in J.items():
        if name.startswith("left_"):
            k = J["right_" + name[5:]]
            np.testing.assert_allclose(REST_OFFSETS[k], REST_OFFSETS[j] * np.array([-1.0, 1.0, 1.0]))


def test_joint_limits_shape_and_anatomy() -> None:
    lim = JOINT_LIMITS
    assert lim.shape == (24, 3, 2) and lim.dtype == np.float64
    assert np.all(lim[..., 0] < lim[..., 1])
    np.testing.assert_array_equal(lim[0, :, 0], -3.2)
    np.testing.assert_array_equal(lim[0, :, 1], 3.2)
    assert np.all(np.abs(lim[1:]) <= math.pi)
    # Knees flex one way only (+x), barely hyperextend.
    for knee in ("left_knee", "right_knee"):
        low, high = lim[J[knee], 0]
        assert -0.2 <= low <= 0.0 and high > 2.0
    # Elbows flex one way only: -y on the left, +y on the right.
    low, high = lim[J["left_elbow"], 1]
    assert high <= 0.2 and low < -2.0
    low, high = lim[J["right_elbow"], 1]
    assert low >= -0.2 and high > 2.0
    # Spine and neck moderate.
    for name in ("spine1", "spine2", "spine3", "neck", "head"):
        assert np.all(np.abs(lim[J[name]]) <= 1.2)
    # Right side mirrors left: x range equal, y and z ranges negated.
    for name, j in J.items():
        if name.startswith("left_"):
            k = J["right_" + name[5:]]
            np.testing.assert_array_equal(lim[k, 0], lim[j, 0])
            np.testing.assert_array_equal(lim[k, 1:], -lim[j, 1:, ::-1])


def test_joint_limit_signs_move_limbs_the_anatomical_way() -> None:
    """At the flexion end of each range, the limb ends up where a real body would put it."""

    def flexed(joint: str, axis: int, end: int) -> torch.Tensor:
        """FK of the rest pose with ``joint`` turned towards limit ``end`` (capped at 90 degrees)."""
        limit = float(JOINT_LIMITS[J[joint], axis, end])
        assert (limit > 1.0) if end == 1 else (limit < -1.0)  # a real flexion range, not a sliver
        p = torch.zeros(72, dtype=torch.float64)
        p[3 * J[joint] + axis] = math.copysign(min(abs(limit), math.pi / 2), limit)
        return forward_kinematics(p)

    x = flexed("left_knee", 0, 1)
    assert x[J["left_ankle"], 2] < x[J["left_knee"], 2] - 0.3  # foot swings behind the knee
    x = flexed("right_knee", 0, 1)
    assert x[J["right_ankle"], 2] < x[J["right_knee"], 2] - 0.3
    x = flexed("left_hip", 0, 0)
    assert x[J["left_knee"], 2] > 0.3  # thigh swings forwards
    x = flexed("left_elbow", 1, 0)
    assert x[J["left_wrist"], 2] > x[J["left_elbow"], 2] + 0.2  # forearm folds forwards
    x = flexed("right_elbow", 1, 1)
    assert x[J["right_wrist"], 2] > x[J["right_elbow"], 2] + 0.2
    x = flexed("left_shoulder", 1, 0)
    assert x[J["left_wrist"], 2] > 0.4  # arm swings forwards
    x = flexed("left_shoulder", 2, 0)
    assert x[J["left_wrist"], 1] < x[J["left_shoulder"], 1] - 0.4  # arm lowers to the side


# ----------------------------------------------------------------------------- Rodrigues


def test_axis_angle_matches_scipy() -> None:
    rng = np.random.default_rng(0)
    axes = rng.normal(size=(40, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate(
        [
            rng.uniform(0.0, 3.1, size=20),
            [0.0, 1e-12, 1e-9, 1e-6, 1e-4, 9.99e-4, 1.001e-3, 1e-2, 0.5, math.pi],
        ]
    )
    angles = np.concatenate([angles, rng.uniform(3.2, 10.0, size=10)])  # > pi wraps around
    vecs = axes * angles[:, None]
    vecs[20] = 0.0
    got = axis_angle_to_matrix(torch.from_numpy(vecs)).numpy()
    want = Rotation.from_rotvec(vecs).as_matrix()
    np.testing.assert_allclose(got, want, atol=1e-12, rtol=0)
    assert got.dtype == np.float64
    # Small angles on both sides of the Taylor switch: compare R - I *relatively*, so that an error
    # in the second-order (K^2) coefficient cannot hide below an absolute tolerance.
    small = axes[:8] * np.array([1e-5, 1e-4, 5e-4, 9.9e-4, 1.01e-3, 2e-3, 1e-2, 3e-2])[:, None]
    got = axis_angle_to_matrix(torch.from_numpy(small)).numpy() - np.eye(3)
    want = Rotation.from_rotvec(small).as_matrix() - np.eye(3)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-15)


def test_axis_angle_tiny_angle_is_first_order_correct() -> None:
    v = torch.tensor([[1e-9, -2e-9, 3e-9]], dtype=torch.float64)
    r = axis_angle_to_matrix(v)[0]
    k = torch.tensor([[0.0, -3e-9, -2e-9], [3e-9, 0.0, -1e-9], [2e-9, 1e-9, 0.0]], dtype=torch.float64)
    torch.testing.assert_close(r, torch.eye(3, dtype=torch.float64) + k, atol=1e-17, rtol=0)
    np.testing.assert_array_equal(
        axis_angle_to_matrix(torch.zeros(3, dtype=torch.float64)).numpy(), np.eye(3)
    )


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_axis_angle_is_orthonormal_rotation(dtype: torch.dtype) -> None:
    gen = torch.Generator().manual_seed(1)
    v = 2.0 * torch.randn(6, 7, 3, generator=gen).to(dtype)
    v[0, 0] = 0.0
    v[0, 1] = 1e-8
    r = axis_angle_to_matrix(v)
    assert r.shape == (6, 7, 3, 3) and r.dtype == dtype
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    eye = torch.eye(3, dtype=dtype).expand_as(r)
    torch.testing.assert_close(r @ r.transpose(-1, -2), eye, atol=tol, rtol=0)
    torch.testing.assert_close(torch.linalg.det(r), torch.ones(6, 7, dtype=dtype), atol=tol, rtol=0)
    # The rotation axis is a fixed point: R v = v.
    torch.testing.assert_close((r @ v[..., None])[..., 0], v, atol=10 * tol, rtol=0)


def test_axis_angle_gradient_at_and_near_zero() -> None:
    v = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    r = axis_angle_to_matrix(v)
    (g_all,) = torch.autograd.grad(r.sum(), v)
    assert torch.isfinite(g_all).all()
    # dR/dv at 0 is the cross-product generator: R[1, 0] = v_z + O(|v|^2).
    v = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(axis_angle_to_matrix(v)[1, 0], v)
    torch.testing.assert_close(g, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    # Analytic gradients agree with finite differences on both sides of the Taylor switch.
    for scale in (1e-5, 9e-4, 1.1e-3, 0.7, 2.5):
        x = (scale * torch.tensor([0.6, -0.48, 0.64], dtype=torch.float64)).requires_grad_(True)
        assert torch.autograd.gradcheck(axis_angle_to_matrix, (x,), eps=1e-7, atol=1e-6)


def test_axis_angle_rejects_bad_shape() -> None:
    with pytest.raises(ValueError):
        axis_angle_to_matrix(torch.zeros(4, 2))


# ----------------------------------------------------------------------------- forward kinematics


def test_identity_pose_gives_rest_skeleton() -> None:
    x = forward_kinematics(torch.zeros(72, dtype=torch.float64))
    assert x.shape == (24, 3)
    np.testing.assert_allclose(x.numpy(), _rest_positions_by_loop(), atol=1e-15, rtol=0)
    x32 = forward_kinematics(torch.zeros(3, 72))
    assert x32.dtype == torch.float32 and x32.shape == (3, 24, 3)
    np.testing.assert_allclose(x32[1].numpy(), _rest_positions_by_loop(), atol=1e-6, rtol=0)


def test_root_rotation_rotates_every_joint() -> None:
    gen = torch.Generator().manual_seed(2)
    body = _random_poses(gen, 4)
    body[:, :3] = 0.0
    base = forward_kinematics(body)
    root = torch.randn(4, 3, generator=gen, dtype=torch.float64)
    posed = body.clone()
    posed[:, :3] = root
    rot = torch.from_numpy(Rotation.from_rotvec(root.numpy()).as_matrix())  # (4, 3, 3)
    want = torch.einsum("bij,bkj->bki", rot, base)
    torch.testing.assert_close(forward_kinematics(posed), want, atol=1e-12, rtol=0)
    assert torch.all(forward_kinematics(posed)[:, 0] == 0.0)


def test_bone_lengths_preserved_and_batched() -> None:
    gen = torch.Generator().manual_seed(3)
    poses = _random_poses(gen, 2, 5, scale=1.5)
    x = forward_kinematics(poses)
    assert x.shape == (2, 5, 24, 3) and x.dtype == torch.float64
    lengths = bone_lengths(x)
    assert lengths.shape == (2, 5, 23)
    rest = np.linalg.norm(REST_OFFSETS[1:], axis=1)
    np.testing.assert_allclose(lengths.numpy(), np.broadcast_to(rest, (2, 5, 23)), atol=1e-12, rtol=0)
    # Batched FK equals per-item FK.
    torch.testing.assert_close(x[1, 3], forward_kinematics(poses[1, 3]), atol=1e-14, rtol=0)
    # The pose really moved the joints (so the length check is not vacuous).
    assert (x - forward_kinematics(torch.zeros(72, dtype=torch.float64))).abs().max() > 0.2


def test_bone_lengths_of_rest_skeleton_by_hand() -> None:
    x = torch.from_numpy(_rest_positions_by_loop())
    lengths = bone_lengths(x)
    for j in range(1, 24):
        want = math.dist(x[j].tolist(), x[SMPL_PARENTS[j]].tolist())
        assert lengths[j - 1].item() == pytest.approx(want, abs=1e-14)
    with pytest.raises(ValueError):
        bone_lengths(torch.zeros(5, 22, 3))


def test_left_elbow_quarter_turn_by_hand() -> None:
    """+90 degrees about z at the left elbow: (x, y, z) -> (-y, x, z) for the forearm and hand."""
    pose = torch.zeros(72, dtype=torch.float64)
    pose[3 * J["left_elbow"] + 2] = math.pi / 2
    got = forward_kinematics(pose).numpy()
    rest = _rest_positions_by_loop()

    def quarter_z(v: np.ndarray) -> np.ndarray:
        return np.array([-v[1], v[0], v[2]])

    moved = {J["left_wrist"], J["left_hand"]}
    for j in range(24):
        if j not in moved:
            np.testing.assert_allclose(got[j], rest[j], atol=1e-15, rtol=0)
    elbow = rest[J["left_elbow"]]
    wrist = elbow + quarter_z(REST_OFFSETS[J["left_wrist"]])
    hand = wrist + quarter_z(REST_OFFSETS[J["left_hand"]])
    np.testing.assert_allclose(got[J["left_wrist"]], wrist, atol=1e-12, rtol=0)
    np.testing.assert_allclose(got[J["left_hand"]], hand, atol=1e-12, rtol=0)
    # With the arm along +x in the rest pose, the forearm now points up.
    assert got[J["left_wrist"], 1] - elbow[1] > 0.2
    assert abs(got[J["left_wrist"], 0] - elbow[0]) < 0.05


def test_custom_offsets_scale_and_broadcast() -> None:
    gen = torch.Generator().manual_seed(4)
    poses = _random_poses(gen, 3)
    base = torch.from_numpy(REST_OFFSETS.copy())
    x = forward_kinematics(poses)
    torch.testing.assert_close(forward_kinematics(poses, base), x, atol=0, rtol=0)
    # Per-item offsets (3, 24, 3): item i scaled by s_i gives positions scaled by s_i.
    scales = torch.tensor([0.5, 1.0, 2.0], dtype=torch.float64)
    scaled = forward_kinematics(poses, scales[:, None, None] * base)
    torch.testing.assert_close(scaled, scales[:, None, None] * x, atol=1e-12, rtol=0)
    # float32 offsets follow the poses' dtype.
    assert forward_kinematics(poses, base.float()).dtype == torch.float64
    with pytest.raises(ValueError):
        forward_kinematics(torch.zeros(2, 66))
    with pytest.raises(ValueError):
        forward_kinematics(torch.zeros(72), torch.zeros(22, 3))


def test_fk_is_differentiable_at_zero_pose() -> None:
    pose = torch.zeros(2, 72, dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(forward_kinematics(pose).square().sum(), pose)
    assert torch.isfinite(g).all()
