"""The evaluation protocol on a scripted predictor with known outputs, and FID parity with the official files."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from conftest import official_dataset_files, ramp, write_official

from baselines.reference import GTOracle
from wat.data.candidates import build_candidates
from wat.data.dataset import MotionDataset
from wat.evaluate import (
    Reading,
    draw_histories,
    evaluate,
    evaluate_chains,
    evaluate_seed,
    length_agreement,
    oracle_lengths,
    showcase,
    static_futures,
)
from wat.metrics import frechet_distance
from wat.models.predictor import Predictor
from wat.types import MotionBatch


class Scripted(Predictor):
    """Moves dim 0 at +0.1 per frame for ``move`` frames from the last history pose, then freezes.

    Sample ``i`` of ``k`` is offset by ``0.5 * i`` on dim 1 (orthogonal to the motion, so DTW keeps the
    diagonal) and diversity is known; it records its inputs.
    """

    def __init__(self, move: int) -> None:
        super().__init__()
        self.move = move
        self.calls: list[tuple[torch.Tensor, torch.Tensor]] = []

    def loss(self, batch: MotionBatch, generator: torch.Generator | None):  # pragma: no cover - unused
        raise NotImplementedError

    def sample(self, history, action, k, horizon, generator):
        self.calls.append((history.clone(), action.clone()))
        steps = torch.clamp(torch.arange(1, horizon + 1, dtype=history.dtype), max=self.move)  # (H,)
        move = torch.zeros(horizon, history.shape[-1], dtype=history.dtype)
        move[:, 0] = 0.1 * steps
        offs = torch.zeros(k, history.shape[-1], dtype=history.dtype)
        offs[:, 1] = 0.5 * torch.arange(k, dtype=history.dtype)
        return history[:, -1][:, None, None, :] + move[None, None] + offs[None, :, None, :]  # (B, K, H, D)


@pytest.fixture
def test_split(tmp_path: Path) -> MotionDataset:
    data = {"a": [ramp(30, 2, 0.0, 0.1)], "b": [ramp(30, 2, 5.0, 0.0)]}
    write_official(tmp_path / "t.npz", data, build_candidates(data, 5, 0.1, 3, None))
    return MotionDataset(path=str(tmp_path / "t.npz"), split="test", variant="arrays", stored_dim=2, feature_index=None,
                         actions=["a", "b"], t_his=5, max_len=30, transition_path=None, source="", config_key="")


DS = {"max_len": 30, "t_his": 5, "min_len": 8, "sampler": {"padding": 10}, "stop": {"window": 3, "threshold": 1e-6}}
EV = {"k": 3, "histories_per_action": 2, "batch_histories": 3, "dtw_backend": "exact", "seeds": [1, 2],
      "chain_steps": 3, "chain_histories_per_action": 1, "figure_samples": 2, "diagnostics": True}


def test_protocol_values_on_a_scripted_predictor(test_split: MotionDataset) -> None:
    m, groups = evaluate_seed(Scripted(move=12), test_split, EV, DS, 0, torch.float64, classifier=None)
    # 4 histories x 2 labels groups, K = 3 lengths each; the group means are the metrics
    assert groups["label"].tolist() == [0, 1] * 4 and groups["lengths"].shape == (8, 3)
    assert (groups["lengths"] == 12).all() and groups["div"].mean() == pytest.approx(m["div"])
    assert groups["ade"].shape == (4,) and groups["ade"].mean() == pytest.approx(m["ade"])
    # moves for 12 frames then is static: stop at the first frame whose 3-frame window is constant,
    # i.e. future frame index 11 -> timeline frame 5 + 11 = 16 -> predicted length 12
    assert m["pred_len"] == pytest.approx(12.0) and m["stopped"] == 1.0
    # GT oracle: 'a' (a ramp to its end) stops at its recorded end, 25 future frames; 'b' (constant) at min_len:
    # frame 7, 3 frames. A constant predicted length has no correlation; the error is 12 - oracle per history.
    assert groups["history_action"].tolist() == [0, 0, 1, 1] and groups["oracle_len"].tolist() == [25, 25, 3, 3]
    assert groups["own_len"].tolist() == [12.0] * 4
    assert m["oracle_len"] == pytest.approx(14.0) and m["len_err"] == pytest.approx(-2.0)
    assert np.isnan(m["len_corr"]) and "gt_len" not in m
    # samples differ by constant offsets 0.5 * (j - i) on dim 1: pair distances 0.5, 1.0, 0.5
    assert m["div"] == pytest.approx(2.0 / 3)
    assert m["div_w"] == pytest.approx(2.0 / 3)  # equal lengths, orthogonal offsets: the diagonal path
    # ADE: GT 'a' future = 0.5 + 0.1 t on both dims (t = 0..24); sample i = (0.4 + 0.1 min(t+1, 12), 0.4 + 0.5 i):
    # dim 0 error 0 for t < 12 then 0.1 (t - 11); dim 1 error 0.1 + 0.1 t - 0.5 i; min over i of the mean.
    # GT 'b' is constant 5 = x_N: the best sample is i = 0 with error 0.1 min(t + 1, 12).
    t = np.arange(25)
    err_a = min(np.sqrt(np.where(t < 12, 0.0, 0.1 * (t - 11)) ** 2 + (0.1 + 0.1 * t - 0.5 * i) ** 2).mean()
                for i in range(3))
    err_b = np.sqrt((0.1 * np.minimum(t + 1, 12)) ** 2).mean()
    assert m["ade"] == pytest.approx((err_a + err_b) / 2)
    assert m["ade_w"] <= m["ade"] + 1e-9  # DTW can only lower the aligned error


class ScriptedCVAE(Scripted):
    """:class:`Scripted` with an encoder whose posterior samples are the GT future itself (a perfect code)."""

    def __init__(self, move: int) -> None:
        super().__init__(move)
        self.posterior_batches: list[MotionBatch] = []

    def sample_posterior(self, batch, k, generator):
        self.posterior_batches.append(batch)
        return batch.future[:, None].expand(-1, k, -1, -1)  # (B, K, H, D)


ONE = SimpleNamespace(seeds=[0])
"""Stands in for a one-member evaluator where the classifier reading is scripted."""


def _reading(hits: torch.Tensor) -> object:
    """A one-member :class:`wat.evaluate.Reading` with the given hits (features unused)."""
    from wat.evaluate import Reading

    return Reading(torch.zeros(1, len(hits), 1), hits, hits[None])


def patch_reader(monkeypatch: pytest.MonkeyPatch, reader: Callable[..., Reading]) -> None:
    """Replace the evaluation's classifier reading by ``reader(classifier, motion, stop (N,), label)``, also where
    one pass is read at several frames (``classify_at_frames``: one call of ``reader`` per frame row, in order)."""
    import wat.evaluate as ev

    monkeypatch.setattr(ev, "classify_at_stop", reader)
    monkeypatch.setattr(ev, "classify_at_frames", lambda c, motion, frames, label: [reader(c, motion, f, label)
                                                                                     for f in frames])


def test_fixed_duration_reading_and_posterior_diagnostics(test_split: MotionDataset,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """``acc_gtlen`` reads every sample at its history's GT length; ``diag_acc_posterior`` decodes the posterior
    of the GT future, shaped as the training sampler shapes a true continuation. A classifier that hits iff it
    reads an even frame index makes each value computable by hand; a method without an encoder reports no
    posterior value."""
    import wat.evaluate as ev

    reads: list[tuple[torch.Tensor, torch.Tensor]] = []

    def fake_classify(classifier, motion, stop, label):  # noqa: ANN001, ANN202
        reads.append((motion.clone(), stop.clone()))
        return _reading(stop % 2 == 0)

    patch_reader(monkeypatch, fake_classify)
    monkeypatch.setattr(ev, "distribution_scores", lambda c, r: {"acc": 100.0 * float(r.hits.float().mean())})
    model = ScriptedCVAE(move=12)
    m, _ = evaluate_seed(model, test_split, EV, DS, 0, torch.float64, classifier=ONE)
    hist = ev.draw_histories(test_split, EV["histories_per_action"], np.random.default_rng(0))
    gt_len = np.array([len(s) - 5 for _, s in hist])  # (4,): 2 histories per action
    n_act, k = 2, EV["k"]
    prior, at_gt, post = reads[0::3], reads[1::3], reads[2::3]
    assert all((st == 5 + 11).all() for _, st in prior) and m["acc"] == 100.0  # 12 frames: stop frame 16
    want_gt = np.repeat(4 + gt_len, n_act * k)
    np.testing.assert_array_equal(torch.cat([st for _, st in at_gt]).numpy(), want_gt)
    assert m["acc_gtlen"] == pytest.approx(100.0 * np.mean(want_gt % 2 == 0))
    assert m["acc_own"] == 100.0 and m["acc_other"] == 100.0
    stops_post = torch.cat([st for _, st in post]).numpy()
    assert m["diag_acc_posterior"] == pytest.approx(100.0 * np.mean(stops_post % 2 == 0))
    assert m["diag_pred_len_posterior"] == pytest.approx(np.mean(stops_post - 5 + 1))
    b = torch.cat([pb.future for pb in model.posterior_batches])  # (4, H, D)
    mask = torch.cat([pb.mask for pb in model.posterior_batches])
    for j, (ai, s) in enumerate(hist):  # the GT frames, then the last one repeated; T + P supervised frames
        t = gt_len[j]
        np.testing.assert_allclose(b[j, :t].numpy(), s[5:])
        np.testing.assert_allclose(b[j, t:].numpy(), np.repeat(s[-1:], b.shape[1] - t, axis=0))
        assert mask[j].tolist() == [1.0] * min(t + 10, b.shape[1]) + [0.0] * max(0, b.shape[1] - t - 10)
        assert int(torch.cat([pb.end_index for pb in model.posterior_batches])[j]) == t - 1
        assert int(torch.cat([pb.action for pb in model.posterior_batches])[j]) == ai
    reads.clear()
    m2, _ = evaluate_seed(Scripted(move=12), test_split, EV, DS, 0, torch.float64, classifier=ONE)
    assert "diag_acc_posterior" not in m2 and m2["acc_own"] == 100.0
    np.testing.assert_equal({k: v for k, v in m2.items() if not k.startswith("diag")},  # NaN equals NaN here
                            {k: v for k, v in m.items() if not k.startswith("diag")})  # the diagnostics' own streams


def test_acc_own_and_acc_other_split_the_hits_by_label_group(test_split: MotionDataset,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """``acc_own`` counts the samples drawn with the history's GT label, ``acc_other`` the rest, diagnostics on
    or off. (1) A classifier that recognises the history's action whatever follows it ('a' starts below 2.5,
    'b' at 5) against a label-ignoring predictor: every own-label sample hits, no other-label one does.
    (2) Random hits: the split read by hand from the protocol's layout (history-major, label, then sample)."""
    import wat.evaluate as ev

    def history_reader(classifier, motion, stop, label):  # noqa: ANN001, ANN202
        return _reading((motion[:, 0, 0] > 2.5).long() == label)

    patch_reader(monkeypatch, history_reader)
    monkeypatch.setattr(ev, "distribution_scores", lambda c, r: {"acc": 100.0 * float(r.hits.float().mean())})
    for diagnostics in (True, False):
        m, _ = evaluate_seed(Scripted(move=12), test_split, {**EV, "diagnostics": diagnostics}, DS, 0,
                             torch.float64, classifier=ONE)
        assert (m["acc_own"], m["acc_other"], m["acc"]) == (100.0, 0.0, 50.0)
    coin = torch.Generator().manual_seed(0)
    drawn: list[torch.Tensor] = []

    def random_hits(classifier, motion, stop, label):  # noqa: ANN001, ANN202
        hits = torch.rand(len(stop), generator=coin) < 0.5
        drawn.append(hits)
        return _reading(hits)

    patch_reader(monkeypatch, random_hits)
    ev3 = {**EV, "diagnostics": False, "batch_histories": 4}  # one chunk: 4 histories x 2 labels x K samples
    m, _ = evaluate_seed(Scripted(move=12), test_split, ev3, DS, 0, torch.float64, classifier=ONE)
    at_stop = drawn[0].view(4, 2, EV["k"])  # drawn[1] is the fixed-duration reading (acc_gtlen)
    own_label = [ai for ai, _ in ev.draw_histories(test_split, 2, np.random.default_rng(0))]  # [0, 0, 1, 1]
    own = torch.stack([at_stop[j, ai] for j, ai in enumerate(own_label)])  # (4, K)
    other = torch.stack([at_stop[j, 1 - ai] for j, ai in enumerate(own_label)])
    assert m["acc_own"] == pytest.approx(100.0 * own.float().mean().item())
    assert m["acc_other"] == pytest.approx(100.0 * other.float().mean().item())
    assert m["acc"] == pytest.approx((m["acc_own"] + m["acc_other"]) / 2)
    assert 0 < m["acc_own"] != m["acc_other"]  # the draw separates the two groups


class Truncated(GTOracle):
    """The GT oracle's future (a ramp that moves up to its end) frozen ``early`` frames before the end."""

    def __init__(self, early: int) -> None:
        super().__init__(splits=["test"])
        self.early = early

    def sample(self, history, action, k, horizon, generator):
        y = super().sample(history, action, k, horizon, generator)  # (B, K, H, D)
        moving = (y[:, 0] != y[:, 0, -1:]).any(-1).sum(-1)  # (B,) = T - 1: the frames before the last real one
        src = torch.minimum(torch.arange(horizon)[None, :], (moving - self.early)[:, None])  # (B, H)
        return torch.gather(y, 2, src[:, None, :, None].expand(-1, k, -1, y.shape[-1]))


def ramps(tmp_path: Path) -> MotionDataset:
    """Ramps of distinct lengths (15-30 frames) and starts (distinct history windows) that move up to their end."""
    data = {"a": [ramp(n, 2, 0.3 * i, 0.1) for i, n in enumerate((20, 27, 30))],
            "b": [ramp(n, 2, 10.0 + 0.3 * i, -0.1) for i, n in enumerate((15, 24))]}
    write_official(tmp_path / "r.npz", data, build_candidates(data, 5, 0.1, 3, None))
    return MotionDataset(path=str(tmp_path / "r.npz"), split="test", variant="arrays", stored_dim=2,
                         feature_index=None, actions=["a", "b"], t_his=5, max_len=30, transition_path=None, source="",
                         config_key="")


def test_length_against_the_gt_oracle(tmp_path: Path) -> None:
    """``len_err`` / ``len_corr`` by hand: the GT future itself gives 0 and 1, the same motion stopping n frames
    early gives -n (and 1), a fixed length NaN; the oracle length is eq. 8 on ``[x; y_gt]``, not the recorded one."""
    test_set = ramps(tmp_path)
    ev = {**EV, "histories_per_action": 4, "chain_steps": 0}
    hist = draw_histories(test_set, 4, np.random.default_rng(0))
    recorded = np.array([len(s) - 5 for _, s in hist])  # ramps: eq. 8 stops at the recorded end
    assert len(set(recorded.tolist())) > 2
    for early in (0, 2, 3):
        model = Truncated(early)
        model.attach({"test": test_set})
        m, groups = evaluate_seed(model, test_set, ev, DS, 0, torch.float64, classifier=None)
        np.testing.assert_array_equal(groups["oracle_len"], recorded)
        np.testing.assert_array_equal(groups["own_len"], recorded - early)
        assert m["oracle_len"] == pytest.approx(recorded.mean()) and m["len_err"] == pytest.approx(-early)
        assert m["len_corr"] == pytest.approx(1.0) and m["pred_len"] == pytest.approx(recorded.mean() - early)
    m, _ = evaluate_seed(Scripted(move=12), test_set, ev, DS, 0, torch.float64, classifier=None)
    assert m["len_err"] == pytest.approx(12 - recorded.mean()) and np.isnan(m["len_corr"])
    # a method's own stop strategy does not change the oracle length (always eq. 8)
    m2, groups2 = evaluate_seed(Scripted(move=12), test_set, ev, DS, 0, torch.float64, classifier=None,
                                stop_fn=lambda full, action, gen: torch.full((len(full),), 5 + 9))
    np.testing.assert_array_equal(groups2["oracle_len"], recorded)
    assert m2["len_err"] == pytest.approx(10 - recorded.mean()) and m2["oracle_len"] == m["oracle_len"]


def test_oracle_length_stops_inside_a_hold_and_never_without_static_frames() -> None:
    """A GT that holds mid-motion is stopped at its hold (shorter than recorded); one that moves up to the horizon
    never stops (length H); :func:`length_agreement` by hand."""
    t_his, horizon = 2, 12
    ds = {"min_len": 3, "stop": {"window": 3, "threshold": 1e-6}}
    hold = torch.tensor([0.0, 1, 2, 3, 3, 3, 3, 4, 5, 6])  # moves, holds 4 frames (timeline 3..6), moves
    gt_pad = torch.zeros(2, horizon, 1, dtype=torch.float64)
    gt_pad[0, :8, 0] = hold[2:]
    gt_pad[1, :, 0] = torch.arange(2.0, 2 + horizon)  # a ramp to the end of the horizon
    history = torch.tensor([[[0.0], [1.0]], [[0.0], [1.0]]], dtype=torch.float64)  # (2, t_his, 1)
    lens = oracle_lengths(history, gt_pad, torch.tensor([8, horizon]), horizon, ds)
    assert lens.tolist() == [3 - t_his + 1, horizon]  # timeline frame 3 (window 3, 3, 3), and the last frame
    np.testing.assert_array_equal(static_futures(gt_pad, torch.tensor([8, horizon]), horizon)[0, 8:, 0].numpy(),
                                  [6.0] * 4)
    err, corr = length_agreement(torch.tensor([1.0, 2.0, 6.0]), torch.tensor([2.0, 4.0, 3.0]))
    p, o = np.array([1.0, 2.0, 6.0]), np.array([2.0, 4.0, 3.0])
    assert err == pytest.approx(0.0) and corr == pytest.approx(np.corrcoef(p, o)[0, 1])
    assert np.isnan(length_agreement(torch.tensor([1 / 3] * 3), torch.tensor([1.0, 2.0, 3.0]))[1])
    assert np.isnan(length_agreement(torch.tensor([4.0]), torch.tensor([5.0]))[1])


def test_every_history_is_conditioned_on_every_label(test_split: MotionDataset) -> None:
    p = Scripted(move=12)
    evaluate_seed(p, test_split, EV, DS, 0, torch.float64, classifier=None)
    labels = torch.cat([a for _, a in p.calls])
    assert labels.tolist() == [0, 1] * 4  # 4 histories (2 per action) x 2 labels, history-major


def test_chains_continue_each_sample_from_its_stop(test_split: MotionDataset) -> None:
    p = Scripted(move=12)
    out = evaluate_chains(p, test_split, EV, DS, 0, torch.float64, classifier=None)
    assert {f"step{s}_{m}" for s in (1, 2, 3) for m in ("div", "div_w", "pred_len")} <= set(out)
    (h1, _), (h2, _), (h3, _) = p.calls
    assert h1.shape == h2.shape == (2 * 3, 5, 2)  # B*K chains, t_his frames
    # step 2 history = the 5 frames ending at step 1's stop: x_N + 0.1 * (8..12) on dim 0
    expect = h1[:, -1:, :].repeat(1, 5, 1)
    expect[:, :, 0] += 0.1 * torch.arange(8, 13, dtype=torch.float64)
    torch.testing.assert_close(h2, expect)
    expect3 = h2[:, -1:, :].repeat(1, 5, 1)
    expect3[:, :, 0] += 0.1 * torch.arange(8, 13, dtype=torch.float64)
    torch.testing.assert_close(h3, expect3)
    # each chain draws one sample per step from a deterministic predictor: the K chains coincide
    assert out["step1_div"] == pytest.approx(0.0) and out["step3_pred_len"] == pytest.approx(12.0)


def test_mean_and_std_over_seeds(test_split: MotionDataset) -> None:
    out, groups = evaluate(Scripted(move=12), test_split, EV, DS, torch.float64, classifier=None)
    for m in ("div", "ade", "step3_div"):
        vals = [out[f"{m}_seed1"], out[f"{m}_seed2"]]
        assert out[m] == pytest.approx(np.mean(vals)) and out[f"{m}_std"] == pytest.approx(np.std(vals))
    assert groups["seed"].tolist() == [1] * 8 + [2] * 8 and groups["ade_seed"].tolist() == [1] * 4 + [2] * 4
    assert groups["div_w"][groups["seed"] == 2].mean() == pytest.approx(out["div_w_seed2"])
    assert groups["oracle_len"].shape == groups["own_len"].shape == groups["history_action"].shape == (8,)
    assert groups["oracle_len"][groups["ade_seed"] == 1].mean() == pytest.approx(out["oracle_len_seed1"])
    assert np.isnan(out["len_corr"]) and out["len_err"] == pytest.approx(np.mean([out["len_err_seed1"],
                                                                                  out["len_err_seed2"]]))


def test_showcase_is_one_fixed_history_for_every_label(test_split: MotionDataset) -> None:
    a = showcase(Scripted(move=12), test_split, EV, DS, torch.float64)
    b = showcase(Scripted(move=4), test_split, EV, DS, torch.float64)
    np.testing.assert_array_equal(a["history"], b["history"])  # independent of the method
    assert a["history"].shape == (5, 2) and a["samples"].shape == (2, 2, 30 - 5 + 10, 2)
    assert (a["lengths"] == 12).all() and (b["lengths"] == 4).all()  # stops once the 3-frame window is static
    assert a["chain"].shape == (3, 2, 35, 2) and a["chain_labels"].shape == (3,)
    # step 2 starts from step 1's stop: its first frame moves on from step 1's frame at the stop
    stop1 = int(a["chain_lengths"][0, 0])
    np.testing.assert_allclose(a["chain"][1, 0, 0], a["chain"][0, 0, stop1 - 1] + [0.1, 0.0])


def test_paper_fid_reproduces_the_official_value() -> None:
    from wat.models.classifier import load_gt_statistics

    files = official_dataset_files("grab")
    tr, te = load_gt_statistics(files["train"]), load_gt_statistics(files["test"])
    # official utils/fid.py on these two files (docs/performance.md, "Official FID"): 116.4589830151
    assert frechet_distance(tr["mu"], tr["cov"], te["mu"], te["cov"]) == pytest.approx(116.4589830151, rel=1e-8)
    assert frechet_distance(tr["mu"], tr["cov"], tr["mu"], tr["cov"]) == pytest.approx(0.0, abs=1e-6)
