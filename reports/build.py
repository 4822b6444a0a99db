"""``python -m reports.build``: the paper's Tables 1-6 and the figures, rebuilt from MLflow runs.

Reads the finished runs of one experiment (``reports.runs``), builds every table of the specs
(``reports/tables.yaml``) as LaTeX / Markdown / CSV, draws the figures from the runs' logged
samples (``reports.figures``), and writes everything at once into ``--out`` (default
``reports_out/``): ``table<N>.{tex,md,csv}``, ``tables.md`` (all tables), ``tables.tex`` (a
document that ``\\input``s them; compiles with pdflatex), ``missing.txt`` (the ``python -m wat.run``
commands of the runs a table lacks; also printed) and ``figures/``; with ``--variance-split`` also
``variance_split.{md,csv}``: each cell's variance split into training seeds, evaluation seeds and the
evaluator's classifier seeds, and the differences no larger than the evaluator's own spread
(``reports.variance``). Tables 2, 5 and 6 end each dataset with the
reference rows (GT oracle, label-blind, nearest neighbour); what they flag (a method above the oracle's
own-label Acc or below its FIDs, the label-blind row above chance on other-label Acc) is printed as a warning
and written under the Markdown table.
"""

from __future__ import annotations

import argparse
import logging
import shutil
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from reports.aggregate import OVER
from reports.missing import missing_commands
from reports.render import to_frame, to_latex, to_markdown
from reports.runs import check_identity, load_runs, one_per_seed, only_seeds, parse_seeds
from reports.tables import SpecError, Table, build_table, load_specs
from reports.variance import split_table
from reports.variance import to_markdown as variance_markdown

log = logging.getLogger("reports")

DOCUMENT = r"""\documentclass{article}
\usepackage[margin=2cm,landscape]{geometry}
\usepackage{booktabs}
\begin{document}
%s
\end{document}
"""


def default_tracking() -> tuple[str, str]:
    """The store and experiment ``python -m wat.run`` logs to by default (from the YAML configs)."""
    from omegaconf import OmegaConf

    from wat.config import compose_config
    from wat.tracking import tracking_uri

    cfg = compose_config([])
    tracking = OmegaConf.to_container(cfg.tracking, resolve=True)
    return tracking_uri(tracking, str(cfg.paths.output_dir)), str(tracking["experiment"])


def dataset_has_transitions(name: str) -> bool | None:
    """Whether dataset config ``name`` has real transition sequences (None: no such config)."""
    from wat.config import CONF_DIR, compose_config

    if not (CONF_DIR / "dataset" / f"{name}.yaml").exists():
        return None
    data_cfg = compose_config([f"dataset={name}"]).dataset
    if data_cfg.get("synthetic") is not None:
        return float(data_cfg.synthetic.get("transition_pairs", 0)) > 0
    return data_cfg.get("transition_file") is not None


def order_datasets(specs: Mapping[str, Any], names: Sequence[str]) -> list[str]:
    """``names`` in the specs' ``datasets`` order, unknown names after them alphabetically."""
    known = list(specs.get("datasets") or {})
    return sorted(set(names), key=lambda d: (known.index(d) if d in known else len(known), d))


def table_datasets(spec: Mapping[str, Any], datasets: list[str], runs: pd.DataFrame) -> list[str]:
    """The datasets a table shows: all, or (``only_datasets_with_transitions``) those with transitions."""
    if not spec.get("only_datasets_with_transitions"):
        return datasets
    keep = []
    for d in datasets:
        has = dataset_has_transitions(d)
        if has is None and not runs.empty and "metrics.data_transitions" in runs:
            has = bool((runs.loc[runs["tags.dataset"] == d, "metrics.data_transitions"] > 0).any())
        if has:
            keep.append(d)
    return keep


def build_all(specs: Mapping[str, Any], runs: pd.DataFrame, datasets: Sequence[str] | None, over: str, ddof: int,
              names: Sequence[str] | None = None) -> list[Table]:
    """Every requested table (default: all in the specs), built in memory."""
    present = [] if runs.empty else list(runs["tags.dataset"].unique())
    ordered = order_datasets(specs, datasets if datasets else present)
    names = list(names) if names else list(specs["tables"])
    return [build_table(n, specs, runs, table_datasets(specs["tables"][n], ordered, runs), over, ddof) for n in names]


def write_outputs(tables: list[Table], specs: Mapping[str, Any], over: str, out: Path, missing: list[str],
                  figures_from: Any = None, runs: pd.DataFrame | None = None) -> list[Path]:
    """Write every file into a temporary folder, then move them into ``out`` (all or nothing); with ``runs`` also
    ``variance_split.md`` / ``.csv`` (:mod:`reports.variance`) of every table written."""
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out, prefix=".build-") as tmp:
        stage = Path(tmp)
        md_all, inputs = [], []
        for t in tables:
            if not t.rows:
                log.warning("%s: no dataset to show (%s); not written", t.name,
                            "none has real transitions" if t.spec.get("only_datasets_with_transitions") else "no runs")
                continue
            for flag in t.flags:  # the reference rows' checks (also under the Markdown table)
                log.warning("%s: %s", t.name, flag)
            (stage / f"{t.name}.tex").write_text(to_latex(t, over, specs))
            md = to_markdown(t, specs, over)
            (stage / f"{t.name}.md").write_text(md)
            to_frame(t, specs).to_csv(stage / f"{t.name}.csv", index=False)
            md_all.append(md)
            inputs.append(rf"\input{{{t.name}.tex}}")
        if runs is not None:
            parts = [split_table(t, runs) for t in tables if t.rows and t.spec.get("kind", "stats") != "values"]
            frame = pd.concat([f for f, _ in parts], ignore_index=True) if parts else pd.DataFrame()
            frame.to_csv(stage / "variance_split.csv", index=False)
            (stage / "variance_split.md").write_text(variance_markdown(frame, [x for _, ls in parts for x in ls])
                                                     if not frame.empty else "# Variance split by source\n\nno cells\n")
        (stage / "tables.md").write_text("\n".join(md_all))
        (stage / "tables.tex").write_text(DOCUMENT % "\n\\clearpage\n".join(inputs))
        (stage / "missing.txt").write_text("".join(line + "\n" for line in missing))
        if figures_from is not None:
            figures_from(stage / "figures")
        written = []
        for f in sorted(stage.rglob("*")):
            if f.is_file():
                dst = out / f.relative_to(stage)
                dst.parent.mkdir(parents=True, exist_ok=True)
                shutil.move(str(f), dst)
                written.append(dst)
    return written


def main(argv: Sequence[str] | None = None) -> int:
    """The command line (see the module docstring); returns the exit status."""
    p = argparse.ArgumentParser(prog="python -m reports.build", description=__doc__.split("\n")[0])
    p.add_argument("--out", default="reports_out", help="output folder (default: reports_out/)")
    p.add_argument("--tracking-uri", default=None, help="MLflow store (default: MLFLOW_TRACKING_URI or wat.run's)")
    p.add_argument("--experiment", default=None, help="MLflow experiment (default: wat.run's, 'wat')")
    p.add_argument("--over", choices=OVER, default="eval",
                   help="what the ± is over: evaluation seeds (default), training seeds, or both pooled")
    p.add_argument("--ddof", type=int, default=0, help="std degrees of freedom (0: the official np.std)")
    p.add_argument("--datasets", default=None, help="comma-separated datasets and their order (default: all)")
    p.add_argument("--tables", default=None, help="comma-separated table names (default: all in the specs)")
    p.add_argument("--specs", default=None, help="table spec file (default: reports/tables.yaml)")
    p.add_argument("--no-figures", action="store_true", help="tables only")
    p.add_argument("--include-sweeps", action="store_true", help="also use sweep trials (tag 'study')")
    p.add_argument("--seeds", default=None, help="comma-separated training seeds to use (default: all)")
    p.add_argument("--variance-split", action="store_true",
                   help="also write variance_split.md/.csv: each cell's variance split into training seeds, "
                        "evaluation seeds and the evaluator's classifier seeds (reports/variance.py)")
    p.add_argument("--allow-mixed", action="store_true", help="build a dataset's tables from runs of different data "
                   "files or evaluators (tags data_sha256, evaluator_sha256): only warn")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    uri, experiment = default_tracking()
    if args.tracking_uri:
        uri = args.tracking_uri
    experiment = args.experiment or experiment
    try:
        specs = load_specs(args.specs)
        runs, dropped = one_per_seed(only_seeds(load_runs(uri, experiment, args.include_sweeps),
                                                parse_seeds(args.seeds)))
        for line in dropped:
            log.warning("%s", line)
        check_identity(runs, args.allow_mixed)  # one dataset's tables: one data version, one evaluator
        datasets = args.datasets.split(",") if args.datasets else None
        if runs.empty and not datasets:
            raise LookupError(f"{uri}: experiment {experiment!r} has no finished runs; run python -m wat.run "
                              f"(or python -m reports.reproduce), or pass --datasets to list what is missing")
        tables = build_all(specs, runs, datasets, args.over, args.ddof,
                           args.tables.split(",") if args.tables else None)
    except (SpecError, LookupError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    missing = missing_commands(tables, runs)
    figures = None
    if not args.no_figures:
        from reports.figures import draw_all

        def figures(folder: Path) -> None:
            draw_all(runs, uri, specs, folder, datasets)
    out = Path(args.out)
    written = write_outputs(tables, specs, args.over, out, missing, figures, runs if args.variance_split else None)
    log.info("%d runs from %s (experiment %s) -> %d files in %s", len(runs), uri, experiment, len(written), out)
    if missing:
        log.warning("missing runs (cells show —); to produce them:\n%s", "\n".join(missing))
    return 0


if __name__ == "__main__":
    sys.exit(main())
