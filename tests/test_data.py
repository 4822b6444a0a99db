"""Dataset class, official-format round trips, loader errors, candidates and the weakly-supervised sampler."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import compose_cfg, ramp, resolved, write_official

from wat.data.candidates import build_candidates, opening_window
from wat.data.dataset import MotionDataset
from wat.data.loading import load_split, make_sampler, split_paths
from wat.data.skeleton import BABEL_INDEX_USED
from wat.data.training_sampler import TrainingSampler, estimate_step, future_row, nearest_frame, transition_length
from wat.errors import DataError
from wat.readers import read_npz


def _ds(path: Path, **kw) -> MotionDataset:
    args = dict(path=str(path), split="train", variant="arrays", stored_dim=4, feature_index=None, actions=["a", "b"],
                t_his=4, max_len=20, transition_path=None, source="the authors' release", config_key="dataset.file")
    args.update(kw)
    return MotionDataset(**args)


def _sampler(dataset: MotionDataset, **kw) -> TrainingSampler:
    args = dict(padding=3, weakly_sup=True, gt_transi=False, gt_transi_prob=0.3, pairs_per_history="one",
                retry_other_actions=False, action_with_replacement=True, candidate_top_k=None, candidate_draws=10,
                draw_with_replacement=True, length_check="sequence", step=0.5, step_quantile=0.9, max_t0=5,
                window_fraction=0.1, window_min=3, random_start=False, max_len=20)
    args.update(kw)
    return TrainingSampler(dataset, **args)


# -- pure pieces ---------------------------------------------------------------------------------------
def test_transition_length_formula() -> None:
    # T0 = min(floor(d / step) + 1, max_t0)
    assert transition_length(0.0, 0.08, 25) == 1
    assert transition_length(0.079, 0.08, 25) == 1
    assert transition_length(0.08, 0.08, 25) == 2
    assert transition_length(0.5, 0.08, 25) == 7  # floor(6.25) + 1
    assert transition_length(10.0, 0.08, 25) == 25


def test_nearest_frame_searches_only_the_window() -> None:
    cand = np.array([[5.0], [3.0], [1.2], [1.0]])
    assert nearest_frame(cand, np.array([1.0]), 3) == (2, pytest.approx(0.2))
    assert nearest_frame(cand, np.array([1.0]), 4) == (3, 0.0)
    assert opening_window(300, 0.1, 25) == 30 and opening_window(100, 0.1, 25) == 25
    assert opening_window(12, 0.1, 25) == 12


def test_future_row_layout_masks_and_padding() -> None:
    frames = np.arange(6, dtype=np.float32).reshape(3, 2)  # 3 real frames
    fut, mask, end = future_row(frames, t0=2, horizon=8, padding=2)
    np.testing.assert_array_equal(fut[:2], [frames[0], frames[0]])  # filler = first candidate frame
    np.testing.assert_array_equal(fut[2:5], frames)
    np.testing.assert_array_equal(fut[5:], np.repeat(frames[-1:], 3, axis=0))  # last pose repeated
    np.testing.assert_array_equal(mask, [0, 0, 1, 1, 1, 1, 1, 0])  # T0 unsupervised, T + P supervised
    assert end == 4
    _, mask, end = future_row(frames, t0=0, horizon=4, padding=5)  # padding clipped by the horizon
    np.testing.assert_array_equal(mask, [1, 1, 1, 1])
    assert end == 2
    with pytest.raises(ValueError, match="horizon"):
        future_row(frames, t0=6, horizon=8, padding=0)


def test_estimate_step_hand_made() -> None:
    # displacements: 0.1 x9 per sequence on 1 dim, plus a static tail that must be ignored
    seq = np.concatenate([np.arange(10)[:, None] * 0.1, np.full((20, 1), 0.9)])
    assert estimate_step({"a": [seq]}, 0.5) == pytest.approx(0.1)
    with pytest.raises(ValueError, match="step_quantile"):
        estimate_step({"a": [seq]}, 1.5)


def test_build_candidates_ranks_by_nearest_opening_frame() -> None:
    data = {"a": [ramp(10, 2, 0.0, 0.1), ramp(10, 2, 5.0, 0.0)],
            "b": [ramp(10, 2, 9.0, 0.0), ramp(10, 2, 0.35, 0.0), ramp(10, 2, 0.0, -0.1)]}
    cand = build_candidates(data, t_his=4, window_fraction=0.1, window_min=3, top_k=None)
    # query of a_0 is frame 3 = 0.3 -> b_1 (0.35, d 0.05) < b_2 (opening 0, -0.1, -0.2: d 0.3) < b_0
    np.testing.assert_array_equal(cand["a_0"]["b"], [1, 2, 0])
    np.testing.assert_array_equal(cand["a_0"]["a"], [1])  # itself excluded
    assert set(cand) == {"a_0", "a_1", "b_0", "b_1", "b_2"}
    top = build_candidates(data, t_his=4, window_fraction=0.1, window_min=3, top_k=2)
    np.testing.assert_array_equal(top["a_0"]["b"], [1, 2])


# -- the sampler on hand-made sequences -----------------------------------------------------------------
def test_pseudo_transition_row_t0_and_masks(tiny_official: dict) -> None:
    dataset = _ds(tiny_official["path"])
    # force action 'a' histories from a_0 with the only candidate b_1 (constant 0.35)
    dataset.candidates = {k: {"a": np.array([], dtype=np.int64), "b": np.array([1])} for k in dataset.candidates}
    s = _sampler(dataset)
    rng = np.random.default_rng(0)
    for _ in range(20):
        b = s.sample_arrays(1, rng)
        if b["history_action"][0] == 0 and len(b["action"]) == 2:
            break
    hist = b["history"][0]
    x_n = hist[-1]  # last history pose, constant across dims
    # candidate b_1 is constant 0.35 -> nearest frame 0, d = ||x_N - 0.35|| over 4 dims
    d = np.linalg.norm(x_n - 0.35)
    t0 = min(int(d // 0.5) + 1, 5)
    assert b["t0"][1] == t0
    assert b["action"][1] == 1 and b["history_action"][1] == 0
    h = s.horizon
    assert h == 20 - 4 + 3
    mask = b["mask"][1]
    np.testing.assert_array_equal(mask[:t0], 0)
    np.testing.assert_array_equal(mask[t0 : t0 + 15 + 3], 1)  # T = 15 frames of b_1, then P = 3
    np.testing.assert_array_equal(mask[t0 + 18 :], 0)
    assert b["end_index"][1] == t0 + 15 - 1
    np.testing.assert_allclose(b["future"][1][:t0], 0.35)
    # the GT row: T0 = 0, supervised from frame 0 for f + P frames
    f = len(tiny_official["data"]["a"][0]) - 4 if b["history_action"][0] == 0 else None
    assert b["t0"][0] == 0 and b["mask"][0][:1].all()
    assert b["mask"][0].sum() == min(b["end_index"][0] + 1 + 3, h)
    assert f is None or b["end_index"][0] in (f - 1, len(tiny_official["data"]["a"][1]) - 5,
                                              len(tiny_official["data"]["a"][2]) - 5)


def test_gt_row_is_the_true_continuation(tiny_official: dict) -> None:
    dataset = _ds(tiny_official["path"])
    s = _sampler(dataset, weakly_sup=False, padding=0)
    b = s.sample_arrays(8, np.random.default_rng(1))
    assert len(b["action"]) == 8 and (b["t0"] == 0).all() and (b["action"] == b["history_action"]).all()
    for i in range(8):
        seq = next(x for x in dataset.sequences[dataset.actions[b["action"][i]]]
                   if np.allclose(x[:4], b["history"][i]) and len(x) - 5 == b["end_index"][i])
        np.testing.assert_allclose(b["future"][i][: len(seq) - 4], seq[4:])
        assert b["mask"][i].sum() == len(seq) - 4  # P = 0: only the real frames


def test_length_check_rejects_long_candidates(tiny_official: dict) -> None:
    dataset = _ds(tiny_official["path"], max_len=17)
    # b_1 has 15 frames: 15 + T0 + t_his(4) > 17 always -> no pseudo row in 'sequence' mode
    dataset.candidates = {k: {"a": np.array([], dtype=np.int64), "b": np.array([1])} for k in dataset.candidates}
    s = _sampler(dataset, max_len=17)
    b = s.sample_arrays(10, np.random.default_rng(0))
    assert (b["t0"] == 0).all()
    # horizon mode: 15 + T0 <= 17 - 4 + 3 = 16 only when T0 = 1
    s2 = _sampler(dataset, max_len=17, length_check="horizon", step=100.0)
    b2 = s2.sample_arrays(10, np.random.default_rng(0))
    assert (b2["t0"] == 1).sum() == 10 - (b2["history_action"] == 1).sum() // 2 or (b2["t0"] == 1).any()


def test_pairs_per_history_all_and_retry(tiny_official: dict) -> None:
    dataset = _ds(tiny_official["path"])
    s = _sampler(dataset, pairs_per_history="all", step=100.0)
    b = s.sample_arrays(5, np.random.default_rng(0))
    assert len(b["action"]) == 5 * 3  # GT + one per action, all fit
    one = _sampler(dataset, pairs_per_history="one", step=100.0)
    assert len(one.sample_arrays(5, np.random.default_rng(0))["action"]) == 10


def test_sampler_determinism(tiny_official: dict) -> None:
    dataset = _ds(tiny_official["path"])
    s = _sampler(dataset, random_start=True)
    a = s.sample_arrays(6, np.random.default_rng(42))
    b = s.sample_arrays(6, np.random.default_rng(42))
    c = s.sample_arrays(6, np.random.default_rng(43))
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert any(a[k].shape != c[k].shape or not np.array_equal(a[k], c[k]) for k in a)


def test_gt_transition_rows(tmp_path: Path, tiny_official: dict) -> None:
    poses = np.concatenate([ramp(8, 4, 0.0, 0.0), ramp(4, 4, 0.0, 0.25), ramp(6, 4, 1.0, 0.0)])
    tr = {"a-transition-b": [{"poses": poses, "frame_split": [0, 8, 12, 18], "act": ["a", "transition", "b"]}],
          "a-transition-zzz": [{"poses": poses, "frame_split": [0, 8, 12, 18], "act": ["a", "transition", "zzz"]}]}
    np.savez(tmp_path / "tr.npz", data=np.array(tr, dtype=object))
    dataset = _ds(tiny_official["path"], transition_path=str(tmp_path / "tr.npz"))
    assert len(dataset.transitions) == 1  # the one with an unconfigured action is skipped
    s = _sampler(dataset, weakly_sup=False, gt_transi=True, gt_transi_prob=1.0)
    b = s.sample_arrays(1, np.random.default_rng(0))
    assert len(b["action"]) == 2
    np.testing.assert_array_equal(b["history"][1], poses[4:8])  # t_his frames before the transition
    np.testing.assert_array_equal(b["future"][1][:10], poses[8:])  # transition + next action, supervised
    assert b["mask"][1][:10].all() and b["t0"][1] == 0 and b["action"][1] == 1 and b["history_action"][1] == 0
    with pytest.raises(ValueError, match="no transition sequences"):
        _sampler(_ds(tiny_official["path"]), gt_transi=True)


# -- official format and loader errors ------------------------------------------------------------------
def test_round_trip_arrays_and_dicts_with_slicing(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    seqs = [rng.normal(size=(20 + i, 156)).astype(np.float32) for i in range(3)]
    data = {"walk": [{"poses": s} for s in seqs], "sit": [{"poses": s + 1} for s in seqs]}
    cand = build_candidates({a: [d["poses"] for d in v] for a, v in data.items()}, 5, 0.1, 10, 5)
    write_official(tmp_path / "b_train.npz", data, cand)
    dataset = _ds(tmp_path / "b_train.npz", variant="dicts", stored_dim=156, feature_index=list(BABEL_INDEX_USED),
             actions=["walk", "sit"], t_his=5, max_len=40)
    assert dataset.n_features == 60 and len(dataset) == 6
    np.testing.assert_array_equal(dataset.sequences["walk"][1], seqs[1][:, list(range(30)) + list(range(36, 66))])
    np.testing.assert_array_equal(dataset.raw["sit"][2], seqs[2] + 1)
    for k in cand:
        for a in cand[k]:
            np.testing.assert_array_equal(dataset.candidates[k][a], cand[k][a])
    # arrays variant (HumanAct12-style 72 -> 66)
    data2 = {"walk": [s[:, :72] for s in seqs]}
    write_official(tmp_path / "h_train.npz", data2, build_candidates(data2, 5, 0.1, 10, None))
    ds2 = _ds(tmp_path / "h_train.npz", stored_dim=72, feature_index=list(range(66)), actions=["walk"], t_his=5,
              max_len=40)
    np.testing.assert_array_equal(ds2.sequences["walk"][0], seqs[0][:, :66])


def _broken(tmp_path: Path, data: dict, cand: dict | None = None) -> Path:
    if cand is None:
        cand = {f"{a}_{i}": {b: np.arange(len(data[b])) for b in data} for a in data for i in range(len(data[a]))}
    p = tmp_path / "bad.npz"
    write_official(p, data, cand)
    return p


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("missing", "file not found: .*authors' release.*dataset.file"),
        ("corrupt", "not a readable .npz"),
        ("nokey", "missing key 'data_cand'"),
        ("dim", r"shape \(12, 5\), expected \(T, 4\)"),
        ("nan", "NaN or Inf"),
        ("short", "fewer than t_his \\+ 1"),
        ("long", "more than dataset.max_len"),
        ("absent", r"configured action\(s\) \['b'\] absent"),
        ("cand_range", r"data_cand\['a_0'\]\['a'\] points outside"),
        ("cand_missing", "data_cand has no entry 'a_1'"),
        ("variant", "set dataset.variant=dicts"),
    ],
)
def test_loader_errors(tmp_path: Path, case: str, message: str) -> None:
    good = {"a": [ramp(12, 4, 0, 0.1), ramp(12, 4, 0, 0.2)], "b": [ramp(12, 4, 1, 0.1)]}
    if case == "missing":
        p = tmp_path / "nope.npz"
    elif case == "corrupt":
        p = tmp_path / "c.npz"
        p.write_bytes(b"not a zip")
    elif case == "nokey":
        p = tmp_path / "k.npz"
        np.savez(p, data=np.array(good, dtype=object))
    elif case == "dim":
        p = _broken(tmp_path, {**good, "a": [ramp(12, 5, 0, 0.1), ramp(12, 4, 0, 0.1)]})
    elif case == "nan":
        bad = ramp(12, 4, 0, 0.1)
        bad[3, 1] = np.nan
        p = _broken(tmp_path, {**good, "b": [bad]})
    elif case == "short":
        p = _broken(tmp_path, {**good, "b": [ramp(4, 4, 0, 0.1)]})
    elif case == "long":
        p = _broken(tmp_path, {**good, "b": [ramp(30, 4, 0, 0.1)]})
    elif case == "absent":
        p = _broken(tmp_path, {"a": good["a"]})
    elif case == "cand_range":
        cand = {f"{a}_{i}": {"a": np.array([0, 7]), "b": np.array([0])} for a in good for i in range(len(good[a]))}
        p = _broken(tmp_path, good, cand)
    elif case == "cand_missing":
        cand = {"a_0": {"a": np.array([1]), "b": np.array([0])}, "b_0": {"a": np.array([0]), "b": np.array([])}}
        p = _broken(tmp_path, good, cand)
    else:
        p = _broken(tmp_path, {**good, "b": [{"poses": ramp(12, 4, 0, 0.1)}]})
    with pytest.raises(DataError, match=message) as info:
        _ds(p)
    assert "\n" not in str(info.value)


def test_real_dataset_config_missing_file_is_clear(tmp_path: Path) -> None:
    cfg = compose_cfg(["dataset=grab", f"paths.data_dir={tmp_path}"])
    data_cfg = resolved(cfg, "dataset")
    msg = r"grab_100_501_wact_candi_train.npz .*github.com/wei-mao-2019/WAT.*dataset.file"
    with pytest.raises(DataError, match=msg):
        load_split(data_cfg, str(tmp_path), "train", with_transitions=False)
    assert not any(tmp_path.iterdir())  # nothing written


# -- the embedded synthetic dataset ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def synthetic_splits(tmp_path_factory: pytest.TempPathFactory) -> tuple:
    d = tmp_path_factory.mktemp("data")
    data_cfg = resolved(compose_cfg([f"paths.data_dir={d}"]), "dataset")
    return data_cfg, load_split(data_cfg, str(d), "train", True), load_split(data_cfg, str(d), "test", True), d


def test_synthetic_generation_is_deterministic_and_cached(synthetic_splits: tuple, tmp_path: Path) -> None:
    data_cfg, train, test, d = synthetic_splits
    again = load_split(data_cfg, str(tmp_path), "train", True)  # regenerated from scratch elsewhere
    for a in data_cfg["actions"]:
        for x, y in zip(train.raw[a], again.raw[a], strict=True):
            np.testing.assert_array_equal(x, y)
        for k in train.candidates:
            np.testing.assert_array_equal(train.candidates[k][a], again.candidates[k][a])
    folders = [f for f in (Path(d) / "synthetic").iterdir() if f.is_dir()]  # the lock file aside
    assert len(folders) == 1 and (folders[0] / "spec.json").exists()
    assert split_paths(data_cfg, str(d))["train"][0].parent == folders[0]  # cache hit: same folder, no regeneration
    other = dict(data_cfg, synthetic={**data_cfg["synthetic"], "seed": 1})
    assert split_paths(other, str(d))["train"][0].parent != folders[0]


def test_synthetic_statistics(synthetic_splits: tuple) -> None:
    data_cfg, train, test, _ = synthetic_splits
    n_act = len(data_cfg["actions"])
    g = data_cfg["synthetic"]
    n_train_subj = g["n_subjects"] - g["test_subjects"]
    assert len(train) == n_act * n_train_subj * g["reps"] and len(test) == n_act * g["test_subjects"] * g["reps"]
    for a in data_cfg["actions"]:
        lens = np.array([len(s) for s in train.sequences[a] + test.sequences[a]])
        assert lens.min() >= data_cfg["min_len"] and lens.max() <= data_cfg["max_len"]
        assert lens.max() / lens.min() >= 1.8  # lengths vary within an action
        for s in train.sequences[a]:
            assert s.shape[1] == 72 and np.isfinite(s).all()
            # the clip ends where the motion ends: no rest tail, it still moves above δ in its last window
            tail = s[-data_cfg["stop"]["window"]:]
            assert np.linalg.norm(tail - tail.mean(0), axis=1).mean() > data_cfg["stop"]["threshold"]
            assert np.abs(np.diff(s, axis=0)).max() < 0.5  # no frame-to-frame jumps
    # subject-based split: no subject in both splits
    z_tr = read_npz(train.path)["subjects"].item()
    z_te = read_npz(test.path)["subjects"].item()
    assert not set(sum(z_tr.values(), [])) & set(sum(z_te.values(), []))
    # limited real transitions: only part of the ordered pairs
    pairs = {(t.acts[0], t.acts[-1]) for t in train.transitions}
    assert 0 < len(pairs) < n_act * (n_act - 1)


def test_synthetic_properties_for_the_paper(synthetic_splits: tuple) -> None:
    from wat.data.summary import history_centroid_accuracy

    data_cfg, train, test, _ = synthetic_splits
    acc = history_centroid_accuracy(train, test)
    assert 100 / len(data_cfg["actions"]) + 20 < acc < 100  # histories informative, not perfectly separable
    ends = {a: np.mean([s[-1] for s in train.sequences[a]], 0) for a in data_cfg["actions"]}
    starts = {a: np.mean([s[0] for s in train.sequences[a]], 0) for a in data_cfg["actions"]}
    # not every action ends where it starts (e.g. stand_up starts seated)
    assert max(np.linalg.norm(ends[a] - starts[a]) for a in data_cfg["actions"]) > 1.0
    s = data_cfg["sampler"]
    sampler = make_sampler(train, data_cfg)
    assert sampler.step == pytest.approx(estimate_step(train.raw, s["step_quantile"]))
    b = sampler.sample_arrays(32, np.random.default_rng(0))
    assert (b["t0"][b["t0"] > 0] > 1).mean() > 0.5  # transitions are non-trivial: most need several frames


def test_build_candidates_cli_round_trip(tmp_path: Path) -> None:
    from wat.data.candidates import main

    data = {"a": [ramp(12, 4, 0, 0.1), ramp(12, 4, 0.5, 0.1)], "b": [ramp(12, 4, 1, 0.1)]}
    np.savez(tmp_path / "in.npz", data=np.array(data, dtype=object))
    assert main([str(tmp_path / "in.npz"), str(tmp_path / "out.npz"), "--t-his", "4", "--window-min", "3"]) == 0
    dataset = _ds(tmp_path / "out.npz")
    np.testing.assert_array_equal(dataset.candidates["a_0"]["a"], [1])
    assert main([str(tmp_path / "nope.npz"), str(tmp_path / "x.npz"), "--t-his", "4"]) == 1
    assert not (tmp_path / "x.npz").exists()
