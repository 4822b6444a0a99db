"""The embedded synthetic motion dataset: deterministic, parametric, in the official WAT file format.

Every command defaults to this dataset (no licensed data can be downloaded here). It is generated
from the action recipes of :mod:`wat.data.actions` with per-subject style (amplitude, tempo,
posture offsets, heading), per-repetition variation, start-pose variation and optional sensor
jitter, so that the properties the paper's effects rest on hold (see ``docs/synthetic-data.md`` and
``wat.data.summary``): histories informative of their action, non-trivial transitions, lengths that
vary 2-4x, motions that settle at their end, limited real transitions.

Representation: SMPL axis-angle, 24 joints x 3 = 72 dims incl. the root orientation, no global
translation, ``fps`` frames per second. The ``dicts`` variant stores BABEL-style 156-d SMPL-H
vectors (body dims 0:66 from the same motion, 90 hand dims with a constant per-subject finger curl)
as ``{'poses': ...}`` dicts, so the BABEL code path (and its 156 -> 60 slicing) is exercised.

Files (``<name>_{train,test}.npz``): ``data`` (action -> list of sequences), ``data_cand`` (see
:mod:`wat.data.candidates`) and, beyond the official keys, ``subjects`` (action -> list of subject
ids). With transitions enabled: ``<name>_transi_{train,test}.npz`` with ``data``:
``'A-transition-B'`` -> list of ``{'poses', 'frame_split', 'act'}`` like the official BABEL file.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from wat.data.actions import ACTIONS, POSTURES, ROOT, Action, Y
from wat.data.candidates import build_candidates
from wat.data.skeleton import JOINT_LIMITS
from wat.files import exclusive

log = logging.getLogger(__name__)

GENERATOR_VERSION = 2
"""Part of the cache key. 2: clips end where the action ends (no static tail: the rest is what padding P
adds), and an idle sway keeps every motion above the stop threshold until its end (docs/synthetic-data.md)."""
N_SMPL = 72
MAX_SPEED = 9.0  # rad/s, per axis-angle component (fast sports motion; elite throws reach ~2x that)
SWAY_JOINTS = (1, 2, 3, 6, 9, 12, 13, 14, 15, 16, 17, 18)
"""Joints of the idle sway (hips, spine, neck, collars, head, shoulders, left elbow): each sways on its x and z
axes in quadrature, so the sway's speed (norm over all its channels) is constant."""
SWAY_HZ = (0.7, 1.1)
"""Range of a subject's sway frequency (Hz)."""


@dataclass(frozen=True)
class SyntheticSpec:
    """Everything that determines the generated arrays (its hash names the cache folder).

    Attributes:
        name: file stem, e.g. ``synthetic``.
        actions: action names from :data:`wat.data.actions.ACTIONS`.
        n_subjects: number of subjects; the last ``test_subjects`` form the test split.
        test_subjects: subjects held out for testing (subject-based split as in the paper).
        reps: repetitions per (subject, action).
        fps: frame rate (30 as the paper's BABEL/NTU).
        duration_scale: multiplies every action's duration range.
        min_len: shortest sequence in frames (durations are clipped to it).
        max_len: longest sequence in frames (durations are clipped to it).
        t_his: history length (used to build ``data_cand``).
        jitter: std of i.i.d. Gaussian sensor noise per dim and frame (NTU/VIBE-like), radians.
        sway: ``[lo, hi]`` speed of the idle sway in rad/s (norm over its channels; each repetition draws
            one). People never hold perfectly still: the sway keeps the ground truth moving through holds
            and slow settles until its recorded end, so eq. 8 stops it there. It must exceed the preset's
            stop threshold δ per frame (``lo / fps > δ``; ``docs/synthetic-data.md``).
        amplitude: subject amplitude spread (scale ~ U(1 - a, 1 + a)).
        tempo: subject tempo spread (factor ~ U(1 - t, 1 + t)).
        posture: std of the per-subject posture offset (radians, body joints).
        rep_variation: relative per-repetition variation of amplitude/tempo and posture.
        heading: half-range of the per-subject root heading (radians).
        variant: ``arrays`` (72-d arrays, GRAB/NTU layout) or ``dicts`` (156-d BABEL layout).
        transition_pairs: fraction of ordered action pairs (A != B) with real transitions (0: none).
        transitions_per_pair: transition sequences per covered pair and split.
        transition_frames: ``[lo, hi]`` length range of the transition segment.
        candidate_window_fraction: see :func:`wat.data.candidates.opening_window`.
        candidate_window_min: see :func:`wat.data.candidates.opening_window`.
        candidate_top_k: candidates kept per (sequence, action).
        seed: generator seed.
    """

    name: str
    actions: tuple[str, ...]
    n_subjects: int
    test_subjects: int
    reps: int
    fps: int
    duration_scale: float
    min_len: int
    max_len: int
    t_his: int
    jitter: float
    sway: tuple[float, float]
    amplitude: float
    tempo: float
    posture: float
    rep_variation: float
    heading: float
    variant: str
    transition_pairs: float
    transitions_per_pair: int
    transition_frames: tuple[int, int]
    candidate_window_fraction: float
    candidate_window_min: int
    candidate_top_k: int | None
    seed: int

    def __post_init__(self) -> None:
        unknown = [a for a in self.actions if a not in ACTIONS]
        if unknown:
            raise ValueError(f"dataset.synthetic.actions: unknown action(s) {unknown}; known: {sorted(ACTIONS)}")
        if self.variant not in ("arrays", "dicts"):
            raise ValueError(f"dataset.synthetic.variant must be 'arrays' or 'dicts', got {self.variant!r}")
        if not 0 < self.test_subjects < self.n_subjects:
            raise ValueError("dataset.synthetic.test_subjects must be between 1 and n_subjects - 1")
        if self.min_len <= self.t_his:
            raise ValueError("dataset.synthetic.min_len must exceed t_his")
        if not 0.0 <= self.sway[0] <= self.sway[1]:
            raise ValueError(f"dataset.synthetic.sway must be [lo, hi] with 0 <= lo <= hi (rad/s), "
                             f"got {list(self.sway)}")

    def digest(self) -> str:
        """Stable hash of the spec and the generator version (names the cache folder)."""
        payload = json.dumps({"v": GENERATOR_VERSION, **asdict(self)}, sort_keys=True, default=list)
        return hashlib.sha256(payload.encode()).hexdigest()[:12]


def _smooth(x: np.ndarray) -> np.ndarray:
    """Quintic smoothstep on [0, 1] (zero 1st and 2nd derivative at both ends)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def _plateau(u: np.ndarray, a: float, b: float) -> np.ndarray:
    """Smooth rise / hold / fall bump on the window ``[a, b]`` (rise and fall a quarter each)."""
    r = 0.25 * (b - a)
    return _smooth((u - a) / r) * (1.0 - _smooth((u - (b - r)) / r))


def _posture(name: str) -> np.ndarray:
    vec = np.zeros(N_SMPL)
    for (j, ax), v in POSTURES[name].items():
        vec[3 * j + ax] = v
    return vec


def _channels(d: dict[tuple[int, int], float]) -> np.ndarray:
    vec = np.zeros(N_SMPL)
    for (j, ax), v in d.items():
        vec[3 * j + ax] += v
    return vec


@dataclass(frozen=True)
class _Style:
    amplitude: float
    tempo: float
    offset: np.ndarray  # (72,)
    heading: float
    phase: float
    settle: float
    lead: float
    sway: float  # speed, rad/s
    sway_hz: float
    sway_phase: np.ndarray  # (len(SWAY_JOINTS),)


def synthesize(action: Action, n_frames: int, style: _Style, fps: int) -> np.ndarray:
    """One motion of ``action`` with ``n_frames`` frames in a given style.

    Args:
        action: the recipe.
        n_frames: ``T``.
        style: amplitude/tempo/posture/heading of this subject and repetition.
        fps: frame rate.

    The action's own components come to rest at the settle frame ``style.settle * (T - 1)`` (``u = 1``); the
    idle sway (:data:`SWAY_JOINTS`) never stops. The recorded clip is cut at the settle frame
    (:meth:`_Subject.motion`), so it ends where the action ends and never holds still before.

    Returns:
        ``(T, 72)`` float64 axis-angle poses.
    """
    t = np.arange(n_frames, dtype=np.float64)
    t_end = style.settle * (n_frames - 1)  # the action's own components are at rest from this frame on
    lead = style.lead * t_end  # > 0: the clip starts before the action; < 0: in its course
    u = (t - lead) / max(t_end - lead, 1.0)  # normalised action time, >= 1 once settled
    blend = _smooth(u)[:, None]
    start = _posture(action.start) + _channels(action.extra_start) + style.offset
    end = _posture(action.end) + style.offset
    pose = start + (end - start) * blend  # (T, 72)
    # action dynamics from the action's start (fading in over a short lead-in), out before the end
    env = _smooth((u + 0.05) / 0.3) * (1.0 - _smooth((u - 0.55) / 0.45))
    gates = [_plateau(u, a, b) for a, b, _ in action.arcs]
    for (_, _, chans), g in zip(action.arcs, gates, strict=True):
        pose += style.amplitude * g[:, None] * _channels(chans)[None, :]
    # seconds of "action time" stop advancing at the settle point so oscillations freeze smoothly
    sec = (np.minimum(t, t_end) - lead) / fps * style.tempo
    for j, ax, amp, freq, phase, gate in action.osc:
        g = env if gate == "env" else gates[int(gate)]
        pose[:, 3 * j + ax] += style.amplitude * amp * g * np.sin(2 * np.pi * freq * sec + phase + style.phase)
    pose[:, 3 * ROOT + Y] += style.heading
    # idle sway: x and z of each joint in quadrature, speed style.sway (rad/s) over its 2 * J channels
    w = 2 * np.pi * style.sway_hz
    amp = style.sway / (w * np.sqrt(len(SWAY_JOINTS)))
    theta = w * t[:, None] / fps + style.sway_phase[None, :]  # (T, J)
    joints = np.asarray(SWAY_JOINTS)
    pose[:, 3 * joints + 0] += amp * np.sin(theta)
    pose[:, 3 * joints + 2] += amp * np.cos(theta)
    return pose


def _soft_limits(pose: np.ndarray, margin: float = 0.15) -> tuple[np.ndarray, int]:
    """Keep every angle inside :data:`JOINT_LIMITS` with a C¹ soft saturation (no kinks).

    Inside ``[lo + m, hi - m]`` the angle is unchanged; beyond, it is compressed with ``tanh`` so it
    approaches but never crosses the limit, with a continuous first derivative at the join.

    Returns:
        The limited poses and the number of values that entered the saturation band.
    """
    lo = JOINT_LIMITS[:, :, 0].reshape(-1) + margin
    hi = JOINT_LIMITS[:, :, 1].reshape(-1) - margin
    over, under = pose > hi, pose < lo
    out = np.where(over, hi + margin * np.tanh((pose - hi) / margin), pose)
    out = np.where(under, lo - margin * np.tanh((lo - pose) / margin), out)
    return out, int(over.sum() + under.sum())


class _Subject:
    """Per-subject style with per-repetition variation."""

    def __init__(self, spec: SyntheticSpec, sid: int) -> None:
        rng = np.random.default_rng([spec.seed, 1, sid])
        self.spec = spec
        self.sid = sid
        self.amplitude = rng.uniform(1 - spec.amplitude, 1 + spec.amplitude)
        self.tempo = rng.uniform(1 - spec.tempo, 1 + spec.tempo)
        offset = rng.normal(0.0, spec.posture, N_SMPL)
        offset[:3] = 0.0
        self.offset = offset
        self.heading = rng.uniform(-spec.heading, spec.heading)
        self.finger_curl = rng.uniform(0.1, 0.4)
        self.sway_hz = rng.uniform(*SWAY_HZ)

    def style(self, rng: np.random.Generator) -> _Style:
        v = self.spec.rep_variation
        return _Style(
            amplitude=self.amplitude * rng.uniform(1 - v, 1 + v),
            tempo=self.tempo * rng.uniform(1 - v, 1 + v),
            offset=self.offset + rng.normal(0.0, self.spec.posture * v * 4, N_SMPL) * (np.arange(N_SMPL) >= 3),
            heading=self.heading + rng.normal(0.0, 0.1),
            phase=rng.uniform(-0.6, 0.6),
            settle=rng.uniform(0.78, 0.9),
            lead=rng.uniform(-0.1, 0.3),
            sway=rng.uniform(*self.spec.sway),
            sway_hz=self.sway_hz,
            sway_phase=rng.uniform(0.0, 2 * np.pi, len(SWAY_JOINTS)),
        )

    def motion(self, action_name: str, rng: np.random.Generator) -> np.ndarray:
        """A single-action sequence ``(T, 72)`` (float64, before jitter), ending at its settle frame.

        The recipe is played over ``n`` frames drawn from the action's duration; the clip keeps the frames up
        to the settle point (78-90 % of ``n``: where the action's own motion ends), at least ``min_len``.
        """
        spec = self.spec
        action = ACTIONS[action_name]
        style = self.style(rng)
        lo, hi = action.duration_s
        seconds = rng.uniform(lo, hi) * spec.duration_scale / style.tempo
        n = int(np.clip(round(seconds * spec.fps), spec.min_len, spec.max_len))
        pose = synthesize(action, n, style, spec.fps)
        # physical speed limit: a recipe played too fast for its drawn duration is slowed down
        # (more frames) until no angle moves faster than MAX_SPEED rad/s, or max_len is reached
        limit = MAX_SPEED / spec.fps
        while (speed := np.abs(np.diff(pose, axis=0)).max()) > limit and n < spec.max_len:
            n = min(spec.max_len, int(np.ceil(n * speed / limit * 1.02)))
            pose = synthesize(action, n, style, spec.fps)
        return pose[: max(spec.min_len, int(np.floor(style.settle * (n - 1))) + 1)]


def _finish(pose: np.ndarray, subject: _Subject, rng: np.random.Generator) -> tuple[np.ndarray, int]:
    spec = subject.spec
    if spec.jitter > 0:
        pose = pose + rng.normal(0.0, spec.jitter, pose.shape)
    pose, saturated = _soft_limits(pose)
    if spec.variant == "dicts":
        hands = np.full((len(pose), 90), subject.finger_curl)
        pose = np.concatenate([pose[:, :66], hands], axis=1)
    return pose.astype(np.float32), saturated


def _hermite(p0: np.ndarray, v0: np.ndarray, p1: np.ndarray, v1: np.ndarray, n: int) -> np.ndarray:
    """``n`` in-between frames of a cubic Hermite curve from ``p0`` to ``p1`` (C¹ at both ends)."""
    s = (np.arange(1, n + 1) / (n + 1))[:, None]
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    span = n + 1
    return h00 * p0 + h10 * v0 * span + h01 * p1 + h11 * v1 * span


def transition_pairs(spec: SyntheticSpec) -> list[tuple[str, str]]:
    """The ordered action pairs (A != B) that get real transition sequences (a fixed random subset)."""
    pairs = [(a, b) for a in spec.actions for b in spec.actions if a != b]
    n = int(round(spec.transition_pairs * len(pairs)))
    if n == 0:
        return []
    rng = np.random.default_rng([spec.seed, 2])
    keep = np.sort(rng.choice(len(pairs), size=n, replace=False))
    return [pairs[i] for i in keep]


def _generate_split(spec: SyntheticSpec, subjects: list[_Subject]) -> tuple[dict, dict, int]:
    data: dict[str, list] = {}
    subj: dict[str, list[int]] = {}
    saturated = 0
    for ai, a in enumerate(spec.actions):
        data[a], subj[a] = [], []
        for s in subjects:
            for rep in range(spec.reps):
                rng = np.random.default_rng([spec.seed, 3, s.sid, ai, rep])
                pose, c = _finish(s.motion(a, rng), s, rng)
                saturated += c
                data[a].append({"poses": pose} if spec.variant == "dicts" else pose)
                subj[a].append(s.sid)
    return data, subj, saturated


def _generate_transitions(spec: SyntheticSpec, subjects: list[_Subject], split_id: int) -> dict[str, list]:
    out: dict[str, list] = {}
    for pi, (a, b) in enumerate(transition_pairs(spec)):
        seqs = []
        for k in range(spec.transitions_per_pair):
            rng = np.random.default_rng([spec.seed, 4, split_id, pi, k])
            s = subjects[int(rng.integers(len(subjects)))]
            ma, mb = s.motion(a, rng), s.motion(b, rng)
            cut = int(len(ma) * rng.uniform(0.8, 1.0))  # leave A while it may still be moving
            ma = ma[: max(cut, spec.t_his + 2)]
            n_tr = int(rng.integers(spec.transition_frames[0], spec.transition_frames[1] + 1))
            tr = _hermite(ma[-1], ma[-1] - ma[-2], mb[0], mb[1] - mb[0], n_tr)
            pose, _ = _finish(np.concatenate([ma, tr, mb]), s, rng)
            split = [0, len(ma), len(ma) + n_tr, len(ma) + n_tr + len(mb)]
            seqs.append({"poses": pose, "frame_split": split, "act": [a, "transition", b]})
        out[f"{a}-transition-{b}"] = seqs
    return out


def _search_poses(data: dict[str, list]) -> dict[str, list[np.ndarray]]:
    return {a: [s["poses"] if isinstance(s, dict) else s for s in seqs] for a, seqs in data.items()}


def _save(path: Path, **arrays: object) -> None:
    np.savez(path, **{k: np.array(v, dtype=object) for k, v in arrays.items()})


def generate(spec: SyntheticSpec, out_dir: Path) -> dict[str, object]:
    """Generate both splits (and transitions) into ``out_dir`` and return generation statistics."""
    t_start = time.perf_counter()
    subjects = [_Subject(spec, i) for i in range(spec.n_subjects)]
    n_train = spec.n_subjects - spec.test_subjects
    splits = {"train": subjects[:n_train], "test": subjects[n_train:]}
    stats: dict[str, object] = {"saturated_values": 0}
    for split_id, (split, subs) in enumerate(splits.items()):
        data, subj, saturated = _generate_split(spec, subs)
        stats["saturated_values"] = int(stats["saturated_values"]) + saturated  # type: ignore[call-overload]
        cand = build_candidates(_search_poses(data), spec.t_his, spec.candidate_window_fraction,
                                spec.candidate_window_min, spec.candidate_top_k)
        _save(out_dir / f"{spec.name}_{split}.npz", data=data, data_cand=cand, subjects=subj)
        if spec.transition_pairs > 0:
            _save(out_dir / f"{spec.name}_transi_{split}.npz", data=_generate_transitions(spec, subs, split_id))
    stats["seconds"] = round(time.perf_counter() - t_start, 3)
    return stats


def ensure_synthetic(spec: SyntheticSpec, data_dir: str | os.PathLike[str]) -> Path:
    """Return the cache folder of ``spec`` under ``data_dir``, generating it first if needed.

    The folder is named by the spec's hash and written atomically (a temporary folder renamed into
    place), so an interrupted generation never leaves a half-written dataset behind.
    """
    root = Path(data_dir).expanduser().resolve() / "synthetic"
    final = root / f"{spec.name}-{spec.digest()}"
    if (final / "spec.json").exists():
        return final
    with exclusive(root / f".{final.name}.lock"):  # parallel jobs generate it once; the others wait
        if not (final / "spec.json").exists():
            _generate_into(spec, root, final)
    return final


def _generate_into(spec: SyntheticSpec, root: Path, final: Path) -> None:
    """Generate ``spec`` into a temporary folder of ``root`` and rename it to ``final``."""
    tmp = Path(tempfile.mkdtemp(prefix=f".{spec.name}-", dir=root))
    try:
        stats = generate(spec, tmp)
        (tmp / "spec.json").write_text(json.dumps({"spec": asdict(spec), "stats": stats,
                                                   "generator_version": GENERATOR_VERSION}, indent=2, default=list))
        try:
            tmp.rename(final)
        except OSError:  # another process won the race; its copy is identical
            shutil.rmtree(tmp, ignore_errors=True)
        log.info("generated synthetic dataset %s in %.2f s -> %s", spec.name, stats["seconds"], final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
