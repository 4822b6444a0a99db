"""The reference predictors (baselines/reference.py) by hand on tiny data, and the GT oracle through the protocol."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import ramp, write_official

from baselines.reference import GTOracle, LabelBlind, NearestNeighbour
from wat.data.candidates import build_candidates
from wat.data.dataset import MotionDataset
from wat.errors import DataError
from wat.eval_classifier import EvalClassifier
from wat.evaluate import draw_histories, evaluate_seed
from wat.metrics import stop_frames
from wat.models.classifier import ActionClassifier, classify
from wat.rng import torch_global_seed

T_HIS = 5


def dataset(path: Path, data: dict[str, list[np.ndarray]], split: str) -> MotionDataset:
    """A 2-d, two-action split in the official format (candidates built from it)."""
    write_official(path, data, build_candidates(data, T_HIS, 0.1, 3, None))
    return MotionDataset(path=str(path), split=split, variant="arrays", stored_dim=2, feature_index=None,
                         actions=list(data), t_his=T_HIS, max_len=80, transition_path=None, source="", config_key="")


@pytest.fixture
def splits(tmp_path: Path) -> dict[str, MotionDataset]:
    """test: 'a' a 70-frame ramp (70 // 10 = 7 > t_his: starts 0 and 1) and a 30-frame one (start 0), 'b' a
    40-frame sequence that moves then rests; train: three clips of 'b' with openings at known distances."""
    test = {"a": [ramp(70, 2, 0.0, 0.1), ramp(30, 2, 1.0, 0.2)],
            "b": [np.concatenate([ramp(20, 2, 5.0, -0.05), ramp(20, 2, 4.05, 0.0)])]}
    train = {"a": [ramp(40, 2, 0.0, 0.25), ramp(30, 2, 2.0, -0.25)],
             "b": [ramp(40, 2, 5.0, 0.0), ramp(40, 2, 0.0, 0.1), ramp(40, 2, 0.75, 0.125)]}
    return {"test": dataset(tmp_path / "test.npz", test, "test"), "train": dataset(tmp_path / "train.npz", train,
                                                                                   "train")}


def test_oracle_returns_the_gt_future_then_static_frames_k_copies(splits: dict[str, MotionDataset]) -> None:
    oracle = GTOracle(splits=["test", "val"])  # no val split here: skipped
    oracle.attach(splits)
    seq = splits["test"].sequences["a"][0]  # (70, 2)
    horizon = 80
    for start, dtype in ((0, torch.float64), (1, torch.float32)):  # the protocol's random start, either dtype
        history = torch.from_numpy(seq[start : start + T_HIS]).to(dtype)[None].repeat(2, 1, 1)  # (2, t_his, D)
        y = oracle.sample(history, torch.tensor([0, 1]), 3, horizon, torch.Generator().manual_seed(0))
        assert y.shape == (2, 3, horizon, 2) and y.dtype == dtype
        n = 70 - start - T_HIS  # GT future frames
        want = np.concatenate([seq[start + T_HIS :], np.repeat(seq[-1:], horizon - n, axis=0)])  # (H, D)
        for b in range(2):  # every label, every sample: the same GT future
            for i in range(3):
                np.testing.assert_array_equal(y[b, i].numpy(), want.astype(np.float32))
    # a window that is not one of the protocol's histories (start 2 is beyond the first 10 %), or a changed value
    with pytest.raises(DataError, match="history row 0 matches no history window"):
        oracle.sample(torch.from_numpy(seq[2 : 2 + T_HIS])[None].double(), torch.tensor([0]), 1, horizon, None)
    off = torch.from_numpy(seq[:T_HIS]).double()[None] + 1e-9
    with pytest.raises(DataError, match="matches no history window"):
        oracle.sample(off, torch.tensor([0]), 1, horizon, None)
    with pytest.raises(DataError, match="none of the splits"):
        GTOracle(splits=["val"]).attach(splits)


def test_label_blind_is_the_hand_computed_continuation_for_every_label() -> None:
    history = torch.tensor([[[0.0, 1.0], [1.0, 1.0], [3.0, 0.0]]], dtype=torch.float64)  # x_N = (3, 0), v = (2, -1)
    labels = torch.tensor([0, 1, 2])
    damped = LabelBlind(continuation="damped_velocity", decay=0.5)
    y = damped.sample(history.expand(3, -1, -1), labels, 2, 4, None)  # (3 labels, K = 2, H = 4, D)
    gain = np.array([0.5, 0.75, 0.875, 0.9375])  # sum_{s <= t} 0.5^s
    want = np.array([3.0, 0.0])[None] + gain[:, None] * np.array([2.0, -1.0])[None]  # (H, D)
    for b in range(3):
        for i in range(2):
            np.testing.assert_allclose(y[b, i].numpy(), want, rtol=0, atol=1e-15)
    held = LabelBlind(continuation="hold", decay=0.5).sample(history.expand(3, -1, -1), labels, 2, 4, None)
    np.testing.assert_array_equal(held.numpy(), np.broadcast_to([3.0, 0.0], (3, 2, 4, 2)))
    with pytest.raises(DataError, match="continuation"):
        LabelBlind(continuation="freeze", decay=0.5)
    with pytest.raises(DataError, match="decay"):
        LabelBlind(continuation="damped_velocity", decay=1.0)


def test_nearest_neighbour_joins_the_hand_identified_clip(splits: dict[str, MotionDataset]) -> None:
    """x_N = (1.5, 1.5); the clips of 'b' open (window max(40 // 10, 3) = 4 frames) with: a constant 5 (distance
    3.5 sqrt 2), 0.0..0.3 (nearest frame 3, 1.2 sqrt 2) and 0.75..1.125 (nearest frame 3, 0.375 sqrt 2).
    With step 0.25: T0 = floor(0.53 / 0.25) + 1 = 3 for the nearest; floor(1.70 / 0.25) + 1 = 7, capped at 5, for
    the second. top_k = 2: the K samples are those two joins, as the generator's draws pick them."""
    nn = NearestNeighbour(top_k=2, step=0.25, step_quantile=0.9, max_t0=5, window_fraction=0.1, window_min=3)
    nn.attach(splits)
    clips = splits["train"].sequences["b"]
    horizon, k = 50, 12

    def join(clip: np.ndarray, j: int, t0: int) -> np.ndarray:
        frames = clip[j:]
        return np.concatenate([np.repeat(frames[:1], t0, axis=0), frames,
                               np.repeat(frames[-1:], horizon - t0 - len(frames), axis=0)])

    joins = [join(clips[2], 3, 3), join(clips[1], 3, 5)]  # nearest first
    history = torch.full((1, T_HIS, 2), 1.5, dtype=torch.float64)
    y = nn.sample(history, torch.tensor([1]), k, horizon, torch.Generator().manual_seed(4))
    picks = torch.randint(2, (1, k), generator=torch.Generator().manual_seed(4))[0]  # the draws it makes
    assert y.shape == (1, k, horizon, 2) and set(picks.tolist()) == {0, 1}
    for i in range(k):
        np.testing.assert_array_equal(y[0, i].numpy(), joins[int(picks[i])])
    # top_k = 1: every sample is the nearest clip's join; the requested label picks the clips searched
    nn1 = NearestNeighbour(top_k=1, step=0.25, step_quantile=0.9, max_t0=5, window_fraction=0.1, window_min=3)
    nn1.attach(splits)
    y1 = nn1.sample(history.expand(2, -1, -1), torch.tensor([1, 0]), 3, horizon, torch.Generator().manual_seed(0))
    for i in range(3):
        np.testing.assert_array_equal(y1[0, i].numpy(), joins[0])
    # label 'a': 2.0, 1.75, 1.5 (3-frame window; frame 2 = x_N, d = 0, T0 = 1) is nearer than 0.0..0.75 (0.75 sqrt 2)
    np.testing.assert_array_equal(y1[1, 0].numpy(), join(splits["train"].sequences["a"][1], 2, 1))


def test_oracle_through_the_protocol(splits: dict[str, MotionDataset]) -> None:
    """Div = Div_w = 0 (K identical copies); ``acc_own`` is the classifier's accuracy on the GT futures read at
    their stop; with two actions and a label-ignoring future, ``acc_other = 100 - acc_own``."""
    test = splits["test"]
    ds = {"max_len": 80, "t_his": T_HIS, "min_len": 8, "sampler": {"padding": 10},
          "stop": {"window": 3, "threshold": 1e-6}}
    ev = {"k": 3, "histories_per_action": 3, "batch_histories": 2, "dtw_backend": "exact", "seeds": [1],
          "chain_steps": 0, "chain_histories_per_action": 1, "figure_samples": 2, "diagnostics": True}
    with torch_global_seed(0):
        net = ActionClassifier(n_features=2, n_action=2, nh_rnn=8, nh_mlp=[6, 4], use_bn=False, dropout=0.0)
    net = net.double()
    gt = {"train": (np.zeros(4), np.eye(4)), "test": (np.zeros(4), np.eye(4))}
    classifier = EvalClassifier(members=[net], seeds=[0], gt=[gt], centered=False, info={})
    oracle = GTOracle(splits=["test"])
    oracle.attach(splits)
    m, groups = evaluate_seed(oracle, test, ev, ds, 7, torch.float64, classifier)
    assert m["div"] == 0.0 and m["div_w"] == 0.0 and (groups["div"] == 0).all()
    # by hand: the protocol's histories (its seed), each followed by its GT future and static frames
    horizon = 80 - T_HIS + 10
    hist = draw_histories(test, 3, np.random.default_rng(7))
    full = np.stack([np.concatenate([s, np.repeat(s[-1:], T_HIS + horizon - len(s), axis=0)]) for _, s in hist])
    full_t = torch.from_numpy(full).double()  # (B, t_his + H, D)
    stop = stop_frames(full_t, 3, 1e-6, 8)
    _, logits = classify(net, full_t, stop, 512)
    own = (logits.argmax(1) == torch.tensor([ai for ai, _ in hist])).double()
    assert m["acc_own"] == pytest.approx(100.0 * own.mean().item())
    assert m["acc_other"] == pytest.approx(100.0 - m["acc_own"])
    assert m["pred_len"] == pytest.approx(float((stop - T_HIS + 1).double().mean()))
