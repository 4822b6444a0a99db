"""Reports: statistics, every table on a fixture MLflow store the tests write, LaTeX, figures, CLI, smoke run."""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from conftest import mlflow_runs

from reports.aggregate import aggregate, describe_over
from reports.build import build_all, main, write_outputs
from reports.missing import missing_commands
from reports.render import to_frame, to_latex, to_markdown
from reports.reproduce import load_plan, plan_jobs
from reports.runs import load_runs, one_per_seed, only_seeds, parse_seeds
from reports.tables import SpecError, build_table, load_specs, reference_flags

GOLDEN = Path(__file__).with_name("golden") / "reports"
EVAL_SEEDS = (1, 2)
BASE = {"acc": 50.0, "fid_tr": 10.0, "fid_te": 12.0, "div_w": 1.0, "div": 1.5, "ade_w": 2.0, "ade": 2.5,
        "acc_gtlen": 40.0, "acc_own": 70.0, "acc_other": 30.0, "diag_acc_posterior": 75.0,
        "pred_len": 60.0, "oracle_len": 64.0, "len_err": -4.0, "len_corr": 0.5}
METRICS = [*BASE, *(f"step{s}_{m}" for s in range(1, 6) for m in ("acc", "fid_tr", "fid_te", "div_w", "div"))]
# (dataset, method, backbone, ablation, training seeds), in the order that gives each its group index `gi`:
# 0-4 the Table-2 methods on synthetic, 5-12 the Table 5/6 ablations (RNN, then Transformer), 13-14 GRAB-like,
# 15-17 the reference rows on synthetic. ACTOR is absent; (synthetic, wat, transformer, no_padding), group 7, lacks
# training seed 1; GRAB-like has no reference run.
_ABLATION_PAIRS = (("no_padding", "no_weakly_sup"), ("gt_transi", "gt_transi_weakly_sup"))
GROUPS = [
    *(("synthetic", m, b, "both", (0, 1)) for m, b in
      (("act2mot", "rnn"), ("dlow_vae", "rnn"), ("dlow", "rnn"), ("wat", "rnn"), ("wat", "transformer"))),
    *(("synthetic", "wat", b, a, (0,) if (b, a) == ("transformer", "no_padding") else (0, 1))
      for pair in _ABLATION_PAIRS for b in ("rnn", "transformer") for a in pair),
    *(("synthetic_grab", m, "rnn", "both", (0, 1)) for m in ("wat", "act2mot")),
    *(("synthetic", m, "rnn", "both", (0, 1)) for m in ("oracle", "label_blind", "neighbour")),
]
REF_BASE = {"oracle": {"acc_own": 80.0, "fid_tr": -7.0, "fid_te": -7.0}}
"""The GT oracle's fixture bases: its own-label Acc above every method's, its FIDs below (no flag); the
label-blind row's acc_other (30 + 0.5 * 16 + ...) is above chance (100 / 6): flagged."""
OVERRIDES = "trainer=debug eval=quick tracking.experiment=fixture"


def value(metric: str, gi: int, seed: int, ev: int) -> float:
    """Fixture value: ``BASE + 0.5 * group index + training seed + 0.2 on evaluation seed 2``; Act2Mot's
    ``len_corr`` is NaN (undefined: a constant predicted length), logged as such."""
    if metric == "len_corr" and GROUPS[gi][1] == "act2mot":
        return float("nan")
    base = BASE[metric.split("_", 1)[1] if metric.startswith("step") else metric]
    base = REF_BASE.get(GROUPS[gi][1], {}).get(metric, base)
    step = int(metric[4]) if metric.startswith("step") else 0
    return base + 0.5 * gi + 1.0 * seed + 0.2 * (ev == 2) + 0.1 * step


def _samples(rng: np.random.Generator, n_act: int = 2, n: int = 2, horizon: int = 12, d: int = 72) -> dict:
    return {"groups_div": rng.random(8), "groups_div_w": rng.random(8), "groups_lengths": rng.integers(3, 12, (8, n)),
            "groups_label": np.tile(np.arange(n_act), 4), "show_history": np.linspace(0, 0.2, 4 * d).reshape(4, d),
            "show_history_action": np.asarray(1), "show_samples": 0.1 * rng.standard_normal((n_act, n, horizon, d)),
            "show_lengths": rng.integers(3, horizon, (n_act, n)), "show_chain_labels": np.array([0, 1, 0]),
            "show_chain": 0.1 * rng.standard_normal((3, n, horizon, d)),
            "show_chain_lengths": rng.integers(3, 12, (3, n)),
            "groups_history_action": np.array([0, 1, 0, 1]), "groups_own_len": np.array([5.0, 7.0, 9.0, 7.0]),
            "groups_oracle_len": np.array([6, 8, 10, 8]), "groups_ade_seed": np.array([1, 1, 2, 2]),
            "actions": np.array(["walk", "wave"]), "t_his": np.asarray(4)}


def write_store(tmp: Path, with_samples: bool = True) -> str:
    """A tiny MLflow store with the fixture runs (plus a parent run and a sweep trial that must be ignored)."""
    from mlflow.entities import Metric
    from mlflow.tracking import MlflowClient

    uri = "sqlite:///" + str(tmp / "mlflow.db")
    client = MlflowClient(uri)
    exp = client.create_experiment("fixture", artifact_location=(tmp / "mlartifacts").as_uri())
    client.set_terminated(client.create_run(exp, tags={"kind": "multirun"}).info.run_id)
    client.create_experiment("empty", artifact_location=(tmp / "mlartifacts").as_uri())
    rng = np.random.default_rng(0)
    for gi, (dataset, method, backbone, ablation, seeds) in enumerate(GROUPS):
        for seed in seeds:
            tags = {"dataset": dataset, "method": method, "backbone": backbone, "ablation": ablation, "seed": str(seed),
                    "overrides": f"dataset={dataset} method={method} seed={seed} {OVERRIDES}"}
            rid = client.create_run(exp, tags=tags).info.run_id
            ms = []
            for m in METRICS:
                per = [value(m, gi, seed, e) for e in EVAL_SEEDS]
                ms += [Metric(m, float(np.mean(per)), 0, 0)] + [Metric(f"{m}_seed{e}", v, 0, 0)
                                                               for e, v in zip(EVAL_SEEDS, per, strict=True)]
            data = {"data_len_min": 40, "data_len_max": 120 if dataset == "synthetic" else 250, "data_train": 144,
                    "data_test": 48, "data_transitions": 24 if dataset == "synthetic" else 0, "data_actions": 6}
            ms += [Metric(k, float(v), 0, 0) for k, v in data.items()]
            client.log_batch(rid, metrics=ms)
            if with_samples and dataset == "synthetic" and seed == 0:
                folder = tmp / f"art-{rid}"
                folder.mkdir()
                np.savez_compressed(folder / "eval_samples.npz", **_samples(rng))
                client.log_artifact(rid, str(folder / "eval_samples.npz"))
            client.set_terminated(rid)
    # an unfinished run and a sweep trial: never in a table
    client.create_run(exp, tags={"dataset": "synthetic", "method": "actor", "backbone": "rnn", "ablation": "both",
                                 "seed": "0"})
    trial = client.create_run(exp, tags={"dataset": "synthetic", "method": "actor", "backbone": "rnn",
                                         "ablation": "both", "seed": "0", "study": "lambdas"}).info.run_id
    client.log_metric(trial, "acc", 99.0)
    client.set_terminated(trial)
    return uri


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, pd.DataFrame]:
    tmp = tmp_path_factory.mktemp("store")
    uri = write_store(tmp)
    runs, dropped = one_per_seed(load_runs(uri, "fixture"))
    assert dropped == []
    return uri, runs


@pytest.fixture(scope="module")
def specs() -> dict:
    return load_specs()


# --- statistics -------------------------------------------------------------------------------------------------


def _group(runs: pd.DataFrame, **sel: str) -> pd.DataFrame:
    m = pd.Series(True, index=runs.index)
    for k, v in sel.items():
        m &= runs[f"tags.{k}"] == v
    return runs[m]


def test_aggregate_over_eval_train_and_both_by_hand(store: tuple[str, pd.DataFrame]) -> None:
    _, runs = store
    g = _group(runs, dataset="synthetic", method="wat", backbone="rnn", ablation="both")  # group index 3
    b = 50.0 + 0.5 * 3
    # eval: per evaluation seed the mean over training seeds 0, 1: b + 0.5 and b + 0.7
    st = aggregate(g, "acc", "eval")
    assert (st.mean, st.std, st.n) == pytest.approx((b + 0.6, 0.1, 2))
    # train: per training seed the mean over evaluation seeds: b + 0.1 and b + 1.1
    st = aggregate(g, "acc", "train")
    assert (st.mean, st.std, st.n) == pytest.approx((b + 0.6, 0.5, 2))
    # both: b + {0, 0.2, 1, 1.2}
    st = aggregate(g, "acc", "both")
    assert (st.mean, st.std, st.n) == pytest.approx((b + 0.6, np.std([0, 0.2, 1, 1.2]), 4))
    assert aggregate(g, "acc", "train", ddof=1).std == pytest.approx(np.std([0.1, 1.1], ddof=1))
    assert aggregate(g, "no_such_metric", "eval") is None
    with pytest.raises(ValueError, match="over must be"):
        aggregate(g, "acc", "seeds")


def test_only_seeds_keeps_the_chosen_training_seeds(store: tuple[str, pd.DataFrame], tmp_path: Path,
                                                   capsys: pytest.CaptureFixture) -> None:
    uri, runs = store
    g = _group(runs, dataset="synthetic", method="wat", backbone="rnn", ablation="both")
    # seed 1 alone: its evaluation seeds' values b + 1 and b + 1.2 (the by-hand values above)
    st = aggregate(only_seeds(g, parse_seeds("1")), "acc", "eval")
    assert (st.mean, st.std, st.n) == pytest.approx((50.0 + 0.5 * 3 + 1.1, 0.1, 2))
    assert only_seeds(g, None) is g and len(only_seeds(g, [0, 1])) == 2 and only_seeds(g, [7]).empty
    with pytest.raises(ValueError, match="--seeds must be comma-separated training seeds"):
        parse_seeds("0,one")
    # through the command line: the caption counts one training seed
    out = tmp_path / "one"
    assert main(["--tracking-uri", uri, "--experiment", "fixture", "--out", str(out), "--no-figures", "--seeds", "1",
                 "--tables", "table2"]) == 0
    assert "(averaged over 1 training seed)" in (out / "table2.md").read_text()
    assert main(["--tracking-uri", uri, "--experiment", "fixture", "--out", str(out), "--seeds", "x"]) == 1
    assert capsys.readouterr().err.strip().splitlines()[-1] == \
        "error: --seeds must be comma-separated training seeds (e.g. 0,1), got 'x'"


def test_aggregate_refuses_runs_evaluated_on_different_seeds() -> None:
    runs = pd.DataFrame({"metrics.acc": [1.0, 2.0], "metrics.acc_seed1": [1.0, np.nan],
                         "metrics.acc_seed3": [np.nan, 2.0]})
    with pytest.raises(ValueError, match="different seeds"):
        aggregate(runs, "acc", "eval")
    assert aggregate(runs, "acc", "train").mean == pytest.approx(1.5)


def test_caption_names_what_the_spread_is_over() -> None:
    assert describe_over("eval", (2, 2), (5, 5)) == (r"Mean $\pm$ std over 5 evaluation seeds (averaged over "
                                                     "2 training seeds).")
    assert "1-2 training seeds" in describe_over("train", (1, 2), (5, 5))


def test_load_runs_keeps_finished_training_runs_only(store: tuple[str, pd.DataFrame],
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    _, runs = store
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    load_runs(store[0], "fixture")
    assert "MLFLOW_TRACKING_URI" not in os.environ  # reading a store leaves no global state behind
    assert len(runs) == sum(len(g[-1]) for g in GROUPS)
    assert (runs["status"] == "FINISHED").all() and "actor" not in set(runs["tags.method"])
    with pytest.raises(LookupError, match="no MLflow experiment named 'nope'"):
        load_runs(store[0], "nope")


def test_one_per_seed_keeps_the_newest_duplicate() -> None:
    runs = pd.DataFrame({"run_id": ["a", "b", "c"], "start_time": pd.to_datetime([1, 3, 2]),
                         **{f"tags.{k}": ["x", "x", "x"] for k in ("dataset", "method", "backbone", "ablation")},
                         "tags.seed": ["0", "0", "1"]})
    kept, dropped = one_per_seed(runs)
    assert sorted(kept["run_id"]) == ["b", "c"] and len(dropped) == 1 and dropped[0].startswith("run a")


# --- tables -----------------------------------------------------------------------------------------------------


def _golden(name: str, text: str) -> None:
    path = GOLDEN / name
    if os.environ.get("WAT_UPDATE_GOLDEN"):
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    assert text == path.read_text(), f"{name} differs from {path} (WAT_UPDATE_GOLDEN=1 rewrites it)"


@pytest.mark.parametrize("name", ["table1", "table2", "table3", "table4", "table5", "table6", "diagnostics"])
def test_every_table_matches_its_golden_markdown_and_latex(store: tuple[str, pd.DataFrame], specs: dict,
                                                           name: str) -> None:
    _, runs = store
    (t,) = build_all(specs, runs, None, "eval", 0, [name])
    _golden(f"{name}.md", to_markdown(t, specs, "eval"))
    _golden(f"{name}.tex", to_latex(t, "eval", specs))


def test_table2_cells_best_values_and_missing_runs(store: tuple[str, pd.DataFrame], specs: dict) -> None:
    _, runs = store
    t = build_table("table2", specs, runs, ["synthetic", "synthetic_grab"], "eval")
    df = to_frame(t, specs)
    cell = df[(df["Dataset"] == "Synthetic") & (df["Method"] == "Ours (RNN)") & (df["col_metrics"] == "Acc ↑")]
    assert cell["text"].item() == "52.1 ± 0.1"  # 50 + 0.5 * 3 + 0.6, std 0.1
    # higher Acc is better: the latest group of the block wins (Ours (Tran.), index 4); FID: the first (Act2Mot)
    best = df[df["best"]]
    syn = best[best["Dataset"] == "Synthetic"]
    assert set(syn.loc[syn["col_metrics"] == "Acc ↑", "Method"]) == {"Ours (Tran.)"}
    assert set(syn.loc[syn["col_metrics"] == "FID_te ↓", "Method"]) == {"Act2Mot"}
    # GRAB-like block: only Act2Mot (index 14) and Ours (RNN) (13) exist; Act2Mot has the higher Acc
    grab = best[best["Dataset"] == "GRAB-like"]
    assert set(grab.loc[grab["col_metrics"] == "Acc ↑", "Method"]) == {"Act2Mot"}
    missing = df[df["n"] == 0]
    assert set(zip(missing["Dataset"], missing["Method"], strict=True)) == {
        ("Synthetic", "ACTOR"), ("GRAB-like", "ACTOR"), ("GRAB-like", "DLow"), ("GRAB-like", "Ours (Tran.)"),
        *(("GRAB-like", r) for r in REFERENCE_LABELS)}
    # the reference rows below each dataset's methods: never bold (the oracle has the best Acc and FIDs here)
    refs = df[df["reference"]]
    assert set(refs["Method"]) == set(REFERENCE_LABELS) and not refs["best"].any()
    oracle_acc = refs[(refs["Dataset"] == "Synthetic") & (refs["Method"] == "GT oracle") & (refs["col_metrics"] ==
                                                                                           "Acc ↑")]
    assert oracle_acc["metric"].item() == "acc_own" and oracle_acc["text"].item() == "88.1 ± 0.1"  # 80 + 7.5 + 0.6
    assert [r[1].md for r in t.rows[:8]] == [*METHOD_LABELS, *REFERENCE_LABELS]
    assert (missing["text"] == "—").all()
    assert t.text_latex[2][0] == "---" and "missing run" in to_latex(t, "eval")


# Tables 2 and 5 recomputed from the fixture formula (`value`), independently of reports.aggregate/tables:
# the row labels the paper prints, mapped to the run groups they must show
DATASET_LABELS = {"Synthetic": "synthetic", "GRAB-like": "synthetic_grab"}
METHOD_LABELS = {"Act2Mot": ("act2mot", "rnn"), "DLow": ("dlow", "rnn"), "ACTOR": ("actor", "rnn"),
                 "Ours (RNN)": ("wat", "rnn"), "Ours (Tran.)": ("wat", "transformer")}
REFERENCE_LABELS = {"GT oracle": "oracle", "Label-blind": "label_blind", "Nearest neighbour": "neighbour"}
BACKBONE_LABELS = {"RNN": "rnn", "Tran.": "transformer"}
ABLATION5_LABELS = {"w/o padding": "no_padding", "w/o weakly-sup": "no_weakly_sup", "w/ both": "both"}
METRIC_LABELS = {"Acc ↑": "acc", "FID_tr ↓": "fid_tr", "FID_te ↓": "fid_te", "Div_w ↑": "div_w", "Div ↑": "div"}
TABLES_YAML = Path(__file__).resolve().parents[1] / "reports" / "tables.yaml"


def expected_cells(name: str) -> list[tuple[dict[str, str], tuple[str, str, str, str, str]]]:
    """Every cell of Table 2 / 5: its labels (tidy-frame columns) and (dataset, method, backbone, ablation, metric)."""
    cells = []
    for dl, dataset in DATASET_LABELS.items():
        if name == "table2":  # rows dataset x method, ablation 'both', then the references
            rows = [({"Method": ml}, (m, b, "both")) for ml, (m, b) in METHOD_LABELS.items()]
            rows += [({"Method": rl}, (r, "rnn", "both")) for rl, r in REFERENCE_LABELS.items()]
        else:  # table5: rows dataset x backbone x ablation, method WAT, then the references ("ref." backbone)
            rows = [({"Backbone": bl, "Ablation": al}, ("wat", b, a))
                    for bl, b in BACKBONE_LABELS.items() for al, a in ABLATION5_LABELS.items()]
            rows += [({"Backbone": "ref.", "Ablation": rl}, (r, "rnn", "both")) for rl, r in REFERENCE_LABELS.items()]
        for labels, group in rows:
            for col, metric in METRIC_LABELS.items():
                shown = "acc_own" if (group[0], metric) == ("oracle", "acc") else metric  # the oracle's Acc
                cells.append(({"Dataset": dl, **labels, "col_metrics": col}, (dataset, *group, shown)))
    return cells


def expected_stat(dataset: str, method: str, backbone: str, ablation: str, metric: str, over: str
                  ) -> tuple[float, float, int] | None:
    """Mean, std (ddof 0) and count of a cell from the fixture formula; None for a group without runs.

    eval: per evaluation seed the mean over the training seeds, then mean ± std over the evaluation seeds;
    train: per training seed the mean over the evaluation seeds, then over the training seeds; both: pooled.
    """
    found = [(gi, g[4]) for gi, g in enumerate(GROUPS) if g[:4] == (dataset, method, backbone, ablation)]
    if not found:
        return None
    ((gi, seeds),) = found
    v = np.array([[value(metric, gi, s, e) for e in EVAL_SEEDS] for s in seeds])  # (training, evaluation seeds)
    pop = {"eval": v.mean(axis=0), "train": v.mean(axis=1), "both": v.reshape(-1)}[over]
    if over == "eval":  # the same in closed form: + 0.2 on one of the two evaluation seeds
        base = REF_BASE.get(method, {}).get(metric, BASE[metric])
        assert (pop.mean(), pop.std()) == pytest.approx((base + 0.5 * gi + np.mean(seeds) + 0.1, 0.1))
    return float(pop.mean()), float(pop.std(ddof=0)), int(pop.size)


@pytest.fixture(scope="module", params=["eval", "train", "both"])
def cli_tables(request: pytest.FixtureRequest, store: tuple[str, pd.DataFrame],
               tmp_path_factory: pytest.TempPathFactory) -> tuple[str, Path]:
    """``python -m reports.build --over <over> --tables table2,table5`` on the fixture store: (over, folder)."""
    out = tmp_path_factory.mktemp(f"cli-{request.param}")
    assert main(["--tracking-uri", store[0], "--experiment", "fixture", "--out", str(out), "--no-figures",
                 "--datasets", ",".join(DATASET_LABELS.values()), "--tables", "table2,table5",
                 "--over", request.param]) == 0
    return request.param, out


@pytest.mark.parametrize("name", ["table2", "table5"])
def test_table2_and_table5_cells_follow_the_fixture_formula(store: tuple[str, pd.DataFrame], specs: dict,
                                                             cli_tables: tuple[str, Path], name: str) -> None:
    """Every cell of the tidy frame and of the CSV the CLI writes: mean, std, n and the printed text."""
    _, runs = store
    over, out = cli_tables
    decimals = {k: int(v["decimals"]) for k, v in yaml.safe_load(TABLES_YAML.read_text())["metrics"].items()}
    frame = to_frame(build_table(name, specs, runs, list(DATASET_LABELS.values()), over), specs)
    csv = pd.read_csv(out / f"{name}.csv", keep_default_na=False, na_values=[""])
    cells = expected_cells(name)
    assert len(frame) == len(csv) == len(cells)
    for labels, (dataset, method, backbone, ablation, metric) in cells:
        want = expected_stat(dataset, method, backbone, ablation, metric, over)
        for where, df in (("frame", frame), ("csv", csv)):
            sel = pd.Series(True, index=df.index)
            for col, lab in labels.items():
                sel &= df[col] == lab
            assert sel.sum() == 1, (where, labels)
            row = df[sel].iloc[0]
            assert (row["dataset"], row["method"], row["backbone"], row["ablation"], row["metric"]) == (
                dataset, method, backbone, ablation, metric), (where, labels)
            if want is None:
                assert row["n"] == 0 and row["text"] == "—" and pd.isna(row["mean"]), (where, labels)
                continue
            mean, std, n = want
            d = decimals[metric]
            assert (row["mean"], row["std"]) == pytest.approx((mean, std), abs=1e-9), (where, labels)
            assert row["n"] == n and row["text"] == f"{mean:.{d}f} ± {std:.{d}f}", (where, labels, row["text"])


def test_reference_flags_on_hand_made_values() -> None:
    dec = {"acc_own": 1, "acc_other": 1, "fid_tr": 2, "fid_te": 2}
    oracle = {"acc_own": 90.0, "fid_tr": 1.0, "fid_te": 2.0}
    methods = {"A": {"acc_own": 89.96, "fid_tr": 1.004, "fid_te": 2.5},  # as printed 90.0 and 1.00: equal, no flag
               "B": {"acc_own": 91.0, "fid_tr": 0.5, "fid_te": 2.0},  # above on own-label Acc, below on FID_tr
               "C": {"fid_te": 1.99}}  # below on FID_te; no acc_own: nothing said about it
    flags = reference_flags("Synthetic", methods, oracle, {"acc_other": 16.6}, 100 / 6, dec)
    assert flags == [
        "Synthetic: B has acc_own 91.0 above the GT oracle's 90.0: a prediction cannot beat the GT future "
        "(check the classifier, its statistics, the protocol)",
        "Synthetic: B has fid_tr 0.5 below the GT oracle's 1.0: a prediction cannot beat the GT future "
        "(check the classifier, its statistics, the protocol)",
        "Synthetic: C has fid_te 1.99 below the GT oracle's 2.0: a prediction cannot beat the GT future "
        "(check the classifier, its statistics, the protocol)"]
    (blind,) = reference_flags("NTU", {}, None, {"acc_other": 16.8}, 100 / 6, dec)
    assert blind.startswith("NTU: the label-blind continuation has acc_other 16.8 above chance (16.7 = 100 / #actions)")
    assert reference_flags("NTU", {}, None, {"acc_other": 16.66}, 100 / 6, dec) == []  # 16.7, chance as printed
    assert reference_flags("NTU", methods, None, None, None, dec) == []  # no reference run: nothing to check


def test_reference_flags_of_a_built_table(store: tuple[str, pd.DataFrame], specs: dict) -> None:
    """The fixture's label-blind row (acc_other 30 + 0.5 * 16 + 0.6 = 38.6) is above chance (100 / 6 actions);
    a method's own-label Acc raised above the oracle's (88.1) is flagged too, under the Markdown table."""
    _, runs = store
    t = build_table("table2", specs, runs, ["synthetic", "synthetic_grab"], "eval")
    assert t.flags == ["Synthetic: the label-blind continuation has acc_other 38.6 above chance (16.7 = 100 / "
                       "#actions): Acc rewards futures that ignore the label"]
    assert "**Check:** Synthetic: the label-blind" in to_markdown(t, specs, "eval")
    raised = runs.copy()
    wat_rnn = (raised["tags.method"] == "wat") & (raised["tags.backbone"] == "rnn") & \
        (raised["tags.ablation"] == "both")
    for col in [c for c in raised if c.startswith("metrics.acc_own")]:
        raised.loc[wat_rnn & (raised["tags.dataset"] == "synthetic"), col] = 95.0
    t = build_table("table2", specs, raised, ["synthetic", "synthetic_grab"], "eval")
    assert t.flags[0].startswith("Synthetic: Ours (RNN) has acc_own 95.0 above the GT oracle's 88.1") and \
        len(t.flags) == 2
    (t5,) = build_all(specs, raised, ["synthetic"], "eval", 0, ["table5"])  # Table 5: the RNN block's WAT row
    assert t5.flags[0].startswith("Synthetic: RNN w/ both has acc_own 95.0 above the GT oracle's 88.1")


def test_table6_lists_only_datasets_with_real_transitions(store: tuple[str, pd.DataFrame], specs: dict) -> None:
    _, runs = store
    (t,) = build_all(specs, runs, ["synthetic", "synthetic_grab"], "eval", 0, ["table6"])
    assert {r[0].key for r in t.rows} == {"synthetic"}  # synthetic_grab has no transitions (its config)
    assert [r[2].md for r in t.rows[:4]] == ["w/o both", "w/ gt-transi", "w/ weakly-sup", "w/ both"]


def test_over_train_changes_cells_and_caption(store: tuple[str, pd.DataFrame], specs: dict) -> None:
    _, runs = store
    t = build_table("table2", specs, runs, ["synthetic"], "train")
    assert t.text_md[3][0] == "52.1 ± 0.5" and "over 2 training seeds" in to_markdown(t, specs, "train")


def test_missing_commands_reproduce_the_fixture_settings(store: tuple[str, pd.DataFrame], specs: dict) -> None:
    _, runs = store
    tables = build_all(specs, runs, ["synthetic", "synthetic_grab"], "eval", 0, None)
    cmds = missing_commands(tables, runs)
    assert ("python -m wat.run -m dataset=synthetic method=actor backbone=rnn ablation=both trainer=debug eval=quick "
            "tracking.experiment=fixture seed=0,1") in cmds
    # a group that lacks one training seed gets a command for that seed only
    assert ("python -m wat.run dataset=synthetic method=wat backbone=transformer ablation=no_padding trainer=debug "
            "eval=quick tracking.experiment=fixture seed=1") in cmds
    # DLow: one command; its first stage is found or trained by the run itself (stage1_run_id: auto)
    assert ("python -m wat.run -m dataset=synthetic_grab method=dlow backbone=rnn ablation=both trainer=debug "
            "eval=quick tracking.experiment=fixture seed=0,1") in cmds
    assert not any("stage1_run_id" in c or "method=dlow_vae" in c for c in cmds)
    assert not any("dataset=synthetic_grab" in c and "gt_transi" in c for c in cmds)


def test_bad_specs_fail_with_one_clear_error(store: tuple[str, pd.DataFrame], specs: dict) -> None:
    _, runs = store
    with pytest.raises(SpecError, match="unknown table 'table9'"):
        build_table("table9", specs, runs, ["synthetic"])
    bad = {**specs, "tables": {"t": {"rows": ["dataset"], "columns": ["metrics"], "metrics": ["accuracy"]}}}
    with pytest.raises(SpecError, match="unknown entries \\['accuracy'\\]"):
        build_table("t", bad, runs, ["synthetic"])
    ambiguous = {**specs, "tables": {"t": {"rows": ["dataset"], "columns": ["metrics"], "filter": {"method": "wat"}}}}
    with pytest.raises(SpecError, match="matches 2 groups"):
        build_table("t", {**ambiguous, "tables": {"t": {**ambiguous["tables"]["t"], "filter":
                                                         {"method": "wat", "ablation": "both"}}}}, runs, ["synthetic"])
    # a reproduction scale's `over` is checked before any run trains
    plan = load_plan()
    assert plan["scales"]["converged"]["over"] == "both" and len(plan_jobs(specs, plan, "converged")) == 48
    plan["scales"]["smoke"]["over"] = "seeds"
    with pytest.raises(SpecError, match="scales.smoke.over must be one of \\['eval', 'train', 'both'\\], got 'seeds'"):
        plan_jobs(specs, plan, "smoke")


# --- LaTeX, figures, command line ---------------------------------------------------------------------------------


def test_latex_document_compiles(store: tuple[str, pd.DataFrame], specs: dict, tmp_path: Path) -> None:
    if shutil.which("pdflatex") is None:
        if os.environ.get("WAT_REQUIRE_LATEX"):
            pytest.fail("pdflatex not found but WAT_REQUIRE_LATEX is set (CI installs texlive-latex-recommended)")
        pytest.skip("pdflatex not installed (apt install texlive-latex-recommended)")
    _, runs = store
    tables = build_all(specs, runs, None, "eval", 0, None)
    write_outputs(tables, specs, "eval", tmp_path, missing_commands(tables, runs))
    tex = (tmp_path / "table2.tex").read_text()
    assert r"\toprule" in tex and r"\bottomrule" in tex and r"\textbf{" in tex and r"\cline" not in tex
    res = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "tables.tex"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout[-3000:]
    assert (tmp_path / "tables.pdf").stat().st_size > 10_000


def test_figures_come_from_the_logged_samples(store: tuple[str, pd.DataFrame], specs: dict, tmp_path: Path,
                                              caplog: pytest.LogCaptureFixture) -> None:
    from reports.figures import draw_all, to_smpl

    uri, runs = store
    with caplog.at_level(logging.WARNING, logger="reports"):
        paths = draw_all(runs, uri, specs, tmp_path, ["synthetic"])
    assert "another history" not in caplog.text  # every fixture method shares the showcase history
    names = {p.name for p in paths}
    for stem in ("trajectories_synthetic", "samples_synthetic", "labels_synthetic", "sequence_synthetic",
                 "distributions_synthetic_rnn", "distributions_synthetic_transformer", "lengths_synthetic"):
        assert {f"{stem}.png", f"{stem}.pdf"} <= names
    md = (tmp_path / "lengths_synthetic.md").read_text()  # every fixture artifact: own = oracle - 1 per history
    assert "| Method | walk | wave | all |" in md and "| Ours (RNN) | -1.0 (1.00) | -1.0 (n/a) | -1.0 (1.00) |" in md
    assert "| GT oracle |" in md  # the reference rows' samples too
    assert all(p.stat().st_size > 1000 for p in paths if p.suffix != ".md")
    assert to_smpl(np.ones((3, 165))).shape == (3, 72) and to_smpl(np.ones((3, 165)))[:, 66:].sum() == 0
    assert to_smpl(np.ones((2, 60)))[:, :60].sum() == 120 and to_smpl(np.ones((2, 60)))[:, 60:].sum() == 0


def test_action_lengths_by_hand() -> None:
    """Per action and pooled: the signed mean error and the correlation of own-label with oracle lengths."""
    from reports.figures import action_lengths

    art = {"actions": np.array(["walk", "wave", "jump"]), "groups_history_action": np.array([0, 0, 0, 1, 1]),
           "groups_own_len": np.array([4.0, 6.0, 11.0, 3.0, 3.0]), "groups_oracle_len": np.array([5, 7, 9, 2, 6])}
    t = action_lengths(art).set_index("action")
    assert t.loc["walk", "len_err"] == pytest.approx((-1 - 1 + 2) / 3)
    assert t.loc["walk", "len_corr"] == pytest.approx(np.corrcoef([4, 6, 11], [5, 7, 9])[0, 1])
    assert t.loc["wave", "len_err"] == pytest.approx((1 - 3) / 2) and np.isnan(t.loc["wave", "len_corr"])
    assert t.loc["jump", "n"] == 0 and np.isnan(t.loc["jump", "len_err"])
    assert t.loc["all", "n"] == 5 and t.loc["all", "len_err"] == pytest.approx(-0.4)
    assert t.loc["all", "len_corr"] == pytest.approx(np.corrcoef(art["groups_own_len"], art["groups_oracle_len"])[0, 1])


def test_an_undefined_metric_is_n_a_not_a_dash(store: tuple[str, pd.DataFrame], specs: dict) -> None:
    """Act2Mot logged ``len_corr`` as NaN (and ``len_err``): its cell reads n/a, the caption says why; a group
    without runs stays a dash."""
    _, runs = store
    t = build_table("diagnostics", specs, runs, ["synthetic"], "eval")
    df = to_frame(t, specs)
    cell = df[(df["Method"] == "Act2Mot") & (df["metric"] == "len_corr")]
    assert cell["text"].tolist() == ["n/a"] and cell["mean"].isna().all()
    assert df[(df["Method"] == "ACTOR") & (df["metric"] == "len_corr")]["text"].tolist() == ["—"]
    assert df[(df["Method"] == "DLow") & (df["metric"] == "len_corr")]["text"].tolist() == ["2.10 ± 0.10"]
    assert "n/a: undefined" in to_markdown(t, specs, "eval")


def test_build_cli_writes_everything_or_nothing(store: tuple[str, pd.DataFrame], tmp_path: Path,
                                                capsys: pytest.CaptureFixture) -> None:
    uri, _ = store
    out = tmp_path / "out"
    assert main(["--tracking-uri", uri, "--experiment", "nope", "--out", str(out)]) == 1
    assert "no MLflow experiment named 'nope'" in capsys.readouterr().err and not out.exists()
    assert main(["--tracking-uri", uri, "--experiment", "fixture", "--out", str(out), "--no-figures",
                 "--datasets", "synthetic,synthetic_grab"]) == 0
    for n in range(1, 7):
        assert {(out / f"table{n}.{ext}").exists() for ext in ("tex", "md", "csv")} == {True}
    assert "method=actor" in (out / "missing.txt").read_text()
    assert pd.read_csv(out / "table2.csv").shape[0] == 2 * 8 * 5  # datasets x (methods + references) x metrics
    assert not list(out.glob(".build-*"))
    # an experiment without finished runs: one line, nothing written; a table without datasets is skipped
    assert main(["--tracking-uri", uri, "--experiment", "empty", "--out", str(tmp_path / "e")]) == 1
    assert "has no finished runs" in capsys.readouterr().err and not (tmp_path / "e").exists()
    assert main(["--tracking-uri", uri, "--experiment", "fixture", "--out", str(tmp_path / "g"), "--no-figures",
                 "--datasets", "synthetic_grab"]) == 0
    assert (tmp_path / "g" / "table5.md").exists() and not (tmp_path / "g" / "table6.md").exists()


@pytest.mark.slow
def test_smoke_reproduction_runs_every_table(tmp_path: Path) -> None:
    env = {**os.environ, "WAT_OUTPUT_DIR": str(tmp_path / "out"), "WAT_DATA_DIR": str(tmp_path / "data")}
    env.pop("MLFLOW_TRACKING_URI", None)
    # one of the scale's runs made by hand first, in the default experiment: reproduce must not retrain it
    # but copy its record into the scale's experiment, so its table cell is filled
    plan = load_plan()
    by_hand = subprocess.run([sys.executable, "-m", "wat.run", *plan["scales"]["smoke"]["overrides"]], cwd=tmp_path,
                             env=env, capture_output=True, text=True, timeout=600)
    assert by_hand.returncode == 0, by_hand.stderr[-3000:]
    cmd = [sys.executable, "-m", "reports.reproduce", "--scale", "smoke", "--out", str(tmp_path / "rep")]
    res = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    timings = pd.read_csv(tmp_path / "rep" / "timings.csv")
    assert len(timings) == 16 and (timings["status"] == "finished").all()  # 13 methods' rows + 3 references
    assert timings.set_index("run")["seconds"]["synthetic/wat-rnn/both seed 0"] < 5  # not retrained
    (ad_hoc,) = mlflow_runs(tmp_path / "out" / "mlflow.db")["run_id"]  # experiment "wat"
    rep = mlflow_runs(tmp_path / "out" / "mlflow.db", "reproduce-smoke")
    copy = rep[rep["tags.copied_from_run_id"] == ad_hoc]
    assert len(copy) == 1 and copy["tags.method"].item() == "wat" and copy["status"].item() == "FINISHED"
    parent = rep[rep["tags.kind"] == "reproduce"]["run_id"].item()
    assert (rep[rep["tags.kind"] != "reproduce"]["tags.mlflow.parentRunId"] == parent).all()
    assert sorted(rep["tags.method"].dropna().unique()) == ["act2mot", "actor", "dlow", "dlow_vae", "label_blind",
                                                            "neighbour", "oracle", "wat"]
    t2 = (tmp_path / "rep" / "table2.md").read_text()
    assert "—" not in t2 and "Ours (RNN)" in t2 and (tmp_path / "rep" / "missing.txt").read_text() == ""
    assert (tmp_path / "rep" / "figures" / "sequence_synthetic.png").exists()
    # the scale's `claims: true`: the paper's claims checked on the same runs, one row per comparison
    claims = pd.read_csv(tmp_path / "rep" / "claims.csv")
    assert len(claims) == 18 and set(claims["verdict"]) <= {"holds", "does not hold", "mixed", "no runs"}
    # eval=quick chains 2 steps: only Table 4's step-5 comparison lacks its metric
    assert claims.loc[claims["verdict"] == "no runs", "a"].str.startswith("step5_acc").all()
    again = subprocess.run([*cmd, "--over", "train"], cwd=tmp_path, env=env, capture_output=True, text=True,
                           timeout=300)
    # nothing retrained: every run (in the scale's two worker processes) says so; the seconds are a worker's
    # first imports at most
    assert again.returncode == 0 and again.stderr.count("not retrained") == 16, again.stderr[-3000:]
    assert pd.read_csv(tmp_path / "rep" / "timings.csv")["seconds"].max() < 30
    assert "over 1 training seed (each averaged over" in (tmp_path / "rep" / "table2.md").read_text()  # --over train
