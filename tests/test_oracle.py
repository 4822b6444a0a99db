"""The GT oracle of the protocol (``wat.oracle``, ``wat.data.summary.stop_oracle``, ``dataset.stop.threshold:
auto``): a perfect prediction must be stopped where its motion ends and be read there as at its end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from tests.conftest import compose_cfg
from wat.data.dataset import MotionDataset
from wat.data.loading import STOP_TOLERANCE, load_split, oracle_timeline, resolve_stop_threshold
from wat.data.summary import stop_oracle
from wat.metrics import calibrate_threshold, end_errors, threshold_grid, window_variance
from wat.oracle import jitter_free_twin


def resolved(overrides: list[str]) -> dict:
    from omegaconf import OmegaConf

    return OmegaConf.to_container(compose_cfg(overrides).dataset, resolve=True)


def _file(path: Path, data: dict[str, list[np.ndarray]]) -> Path:
    cand = {f"{a}_{i}": {b: np.array([0]) for b in data} for a in data for i in range(len(data[a]))}
    np.savez(path, data=np.array(data, dtype=object), data_cand=np.array(cand, dtype=object))
    return path


def _dataset(path: Path, actions: list[str]) -> MotionDataset:
    return MotionDataset(path=str(path), split="test", variant="arrays", stored_dim=2, feature_index=None,
                         actions=actions, t_his=4, max_len=40, transition_path=None, source="test", config_key="x")


def _moving(n: int, speed: float) -> np.ndarray:
    """``n`` frames moving at a constant ``speed`` per frame (a circle in 2-d: it never slows down)."""
    th = np.arange(n) * speed / 1.0
    return np.stack([np.cos(th), np.sin(th)], axis=1).astype(np.float32)


CFG = {"max_len": 40, "min_len": 10, "t_his": 4, "sampler": {"padding": 10}, "stop": {"window": 5, "threshold": 0.02}}


def test_oracle_stops_exactly_where_a_built_motion_ends(tmp_path: Path) -> None:
    # motion end = recorded end by construction: moving at 0.1/frame (v ~ 0.12 > δ) up to its last frame.
    # After the end the timeline is static: v_{T-2} = 0.32 * 0.1 = 0.032 >= δ, v_{T-1} = 0 -> j* = T - 1 exactly.
    seqs = {"a": [_moving(20, 0.1), _moving(33, 0.1)], "b": [_moving(15, 0.1)]}
    ds = _dataset(_file(tmp_path / "x.npz", seqs), ["a", "b"])
    motion, end, label = oracle_timeline(ds, CFG)
    assert motion.shape == (3, 50, 2) and end.tolist() == [19, 32, 14] and label.tolist() == [0, 0, 1]
    assert torch.equal(motion[0, 19:], motion[0, 19:20].expand(31, -1))  # the static frames after the end
    assert end_errors(motion, end, 5, 0.02, 10).tolist() == [0, 0, 0]
    r = stop_oracle(ds, CFG)
    assert r["within"] == 1.0 and r["mean_error"] == 0.0 and r["early"] == 0.0
    assert r["mean_future"] == pytest.approx(np.mean([16, 29, 11]))


def test_oracle_flags_a_rest_tail(tmp_path: Path) -> None:
    # the same motions with 12 static frames recorded before their end: eq. 8 stops them 12 frames early
    rest = [np.concatenate([m, np.repeat(m[-1:], 12, 0)]) for m in (_moving(20, 0.1), _moving(25, 0.1))]
    ds = _dataset(_file(tmp_path / "x.npz", {"a": rest, "b": [_moving(15, 0.1)]}), ["a", "b"])
    r = stop_oracle(ds, CFG)
    assert r["within"] == pytest.approx(1 / 3) and r["early"] == pytest.approx(2 / 3)
    assert r["min_error"] == -12 and r["worst"] == {"action": "a", "early": 2}
    assert r["mean_error"] == pytest.approx(-24 / 3)


def test_calibrate_threshold_by_hand() -> None:
    # a slow constant-speed motion (0.01/frame: v ~ 0.012 inside, 0.0104 at T-4, 0.0072 at T-3, 0.0032 at T-2)
    # then static: δ between 0.0104 and 0.012 stops it at T-4 (error -3), δ in (0.0072, 0.0104] at T-3 (-2),
    # δ in (0.0032, 0.0072] at T-2 (-1), δ in (0, 0.0032] at T-1 (0): the best δ is the largest exact one
    m = torch.from_numpy(np.concatenate([_moving(30, 0.01), np.repeat(_moving(30, 0.01)[-1:], 10, 0)])).double()
    v = window_variance(m[None], 5)[0]
    assert v[28].item() == pytest.approx(0.0032, rel=0.02) and v[27].item() == pytest.approx(0.0072, rel=0.02)
    grid = np.array([0.001, 0.003, 0.005, 0.009, 0.011])
    delta, share = calibrate_threshold(m[None], torch.tensor([29]), 5, 10, grid, 0)
    assert (delta, share) == (0.003, 1.0)
    delta, share = calibrate_threshold(m[None], torch.tensor([29]), 5, 10, grid, 2)
    assert (delta, share) == (0.003, 1.0)  # within ±2 for 0.001 .. 0.009: the smallest |error| wins
    assert threshold_grid()[0] == pytest.approx(1e-4) and threshold_grid()[-1] == pytest.approx(1.0)


@pytest.mark.parametrize("preset", ["synthetic", "synthetic_grab", "synthetic_ntu", "synthetic_babel"])
def test_embedded_ground_truth_passes_its_own_stop(preset: str, tmp_path: Path) -> None:
    """Acceptance: >= 95 % of the GT stops within ±2 frames of its end; a jittery preset's noise-free twin too."""
    data_cfg = resolved([f"dataset={preset}", f"paths.data_dir={tmp_path}"])
    for split in ("train", "test"):
        r = stop_oracle(load_split(data_cfg, str(tmp_path), split, with_transitions=False), data_cfg)
        assert r["within"] >= 0.95, (split, r)
    twin = jitter_free_twin(data_cfg, str(tmp_path), "test")
    assert (twin is None) == (data_cfg["synthetic"]["jitter"] == 0)
    if twin is not None:
        r = stop_oracle(twin, data_cfg)
        assert r["early"] == 0.0 and r["min_error"] >= -STOP_TOLERANCE, r
        jittery = load_split(data_cfg, str(tmp_path), "test", with_transitions=False)
        a = jittery.actions[0]
        assert np.abs(twin.sequences[a][0] - jittery.sequences[a][0]).max() > 0  # the twin is noise-free ...
        assert np.abs(twin.sequences[a][0] - jittery.sequences[a][0]).max() < 0.15  # ... of the same motion
    auto = resolve_stop_threshold(data_cfg, str(tmp_path))
    assert 0 < auto < 1


@pytest.mark.slow
def test_default_classifier_reads_the_stopped_ground_truth_as_at_its_end(tmp_path: Path) -> None:
    """Acceptance on the default preset: the evaluation classifier (default settings, trained here) gives the
    test GT read at its eq.-8 stop an Acc within 2 points of the Acc at its recorded end."""
    from wat.oracle import format_report, oracle

    data_cfg = resolved([f"paths.data_dir={tmp_path}"])
    r = oracle(data_cfg, str(tmp_path), str(tmp_path / "out"), centered=False, with_classifier=True)
    c = r["classifier"]
    assert abs(c["at_stop"]["acc"] - c["at_end"]["acc"]) <= 2.0, c
    assert c["at_end"]["acc"] == pytest.approx(c["test_accuracy"])  # the same reading as the classifier's own score
    assert c["at_end"]["fid_te"] == pytest.approx(0.0, abs=1e-6)  # the test GT against its own statistics
    report = format_report(r)
    assert "| test | 48 | 100.0 % |" in report and "| at stop |" in report


def test_oracle_on_real_format_data_with_the_official_classifier(tmp_path: Path) -> None:
    """``dataset=grab`` on GRAB-format files the test writes (165-d, the official 4 actions), scored by the
    authors' GRAB classifier from a clone of the official repository: the same report as on the embedded data.
    One sequence per action holds still for 30 frames before its end: exactly those are flagged."""
    from tests.conftest import official_clone, write_official
    from wat.oracle import oracle

    clone = official_clone()
    if not clone.is_dir():
        pytest.skip(f"no clone of the official WAT repository at {clone} (set WAT_OFFICIAL_DIR)")
    rng = np.random.default_rng(0)

    def seq(n: int, rest: int) -> np.ndarray:  # a smooth random walk at ~0.05 rad/frame, then `rest` still frames
        steps = rng.normal(0.0, 0.05 / np.sqrt(165), (n - rest, 165)).cumsum(0) * 0.2
        walk = np.cumsum(steps + 0.05 / np.sqrt(165), 0)
        return np.concatenate([walk, np.repeat(walk[-1:], rest, 0)]).astype(np.float32)

    actions = ["pass", "lift", "inspect", "drink"]
    for split in ("train", "test"):
        data = {a: [seq(120, 0), seq(150, 0), seq(140, 30)] for a in actions}
        cand = {f"{a}_{i}": {b: np.array([0, 1]) for b in actions} for a in actions for i in range(3)}
        write_official(tmp_path / f"grab_{split}.npz", data, cand)
    data_cfg = resolved(["dataset=grab", f"paths.official_dir={clone}"])
    data_cfg["file"] = str(tmp_path / "grab_{split}.npz")
    r = oracle(data_cfg, str(tmp_path), str(tmp_path / "out"), centered=False, with_classifier=True)
    for split in ("train", "test"):
        s = r["stop"][split]
        assert s["n"] == 12 and s["within"] == pytest.approx(8 / 12) and s["early"] == pytest.approx(4 / 12)
        assert -32 <= s["min_error"] <= -28  # the rest of 30 frames, up to the window's frames
    assert "test_jitter_free" not in r["stop"]  # real data: no noise-free twin
    c = r["classifier"]
    assert c["test_accuracy"] is None and set(c["at_end"]) == {"acc", "fid_tr", "fid_te"}
    assert np.isfinite(c["at_stop"]["fid_tr"]) and 0.0 <= c["at_stop"]["acc"] <= 100.0
