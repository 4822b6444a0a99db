"""``python -m reports.reproduce [--scale smoke|default|paper] [overrides...]``: one command for all tables.

Derives from the table specs every (dataset, method, backbone, ablation) group that Tables 2-6
need on the scale's datasets (plus the runs those need first: DLow's stage 1), runs each for the
scale's training seeds with ``wat.run.run`` (a finished run is skipped by its config hash, an
interrupted one resumes), all nested under one MLflow parent run in the scale's experiment, then
builds every table and figure like ``python -m reports.build``. Scales live in
``reports/reproduce.yaml``; extra Hydra overrides apply to every run. Prints progress with an ETA
and writes ``timings.csv`` (seconds per run) next to the tables.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
import yaml

from reports.aggregate import OVER
from reports.build import build_all, write_outputs
from reports.missing import missing_commands
from reports.runs import load_runs, one_per_seed
from reports.tables import SpecError, load_specs, table_groups

log = logging.getLogger("reports")

PLAN = Path(__file__).with_name("reproduce.yaml")


@dataclass
class Job:
    """One training run: its group selector, seed, and (if any) the job whose run id it needs."""

    select: dict[str, str]
    seed: int
    needs: Job | None = None
    needs_override: str | None = None
    run_id: str | None = None
    seconds: float = 0.0
    status: str = "pending"
    overrides: list[str] = field(default_factory=list)

    def describe(self) -> str:
        """``dataset/method-backbone/ablation seed N``."""
        s = self.select
        return f"{s.get('dataset')}/{s.get('method')}-{s.get('backbone')}/{s.get('ablation')} seed {self.seed}"


def load_plan(path: str | Path | None = None) -> dict[str, Any]:
    """The parsed ``reproduce.yaml``."""
    return yaml.safe_load(Path(path or PLAN).read_text())


def plan_jobs(specs: Mapping[str, Any], plan: Mapping[str, Any], scale: str) -> list[Job]:
    """The runs of ``scale``, dependencies first, in table order (each group once per seed)."""
    if scale not in plan["scales"]:
        raise SpecError(f"unknown scale {scale!r}; reports/reproduce.yaml defines {list(plan['scales'])}")
    sc = plan["scales"][scale]
    groups = table_groups(build_all(specs, pd.DataFrame(), sc["datasets"], "eval", 0, plan["tables"]))
    jobs: list[Job] = []
    for seed in sc["seeds"]:
        made: dict[tuple[tuple[str, str], ...], Job] = {}
        for g in groups:
            req = (plan.get("requires") or {}).get(g.get("method"))
            dep = None
            if req is not None:
                dg = {**g, "method": req["method"]}
                key = tuple(sorted(dg.items()))
                if key not in made:
                    made[key] = Job(dg, int(seed))
                    jobs.append(made[key])
                dep = made[key]
            key = tuple(sorted(g.items()))
            if key not in made:
                made[key] = Job(g, int(seed), needs=dep, needs_override=None if req is None else req["run_id_override"])
                jobs.append(made[key])
    return jobs


def _finished_run_id(uri: str, experiment: str, chash: str) -> str | None:
    from wat.tracking import mlflow_client

    client = mlflow_client(uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        return None
    hits = client.search_runs([exp.experiment_id], f"tags.config_hash = '{chash}' and attributes.status = 'FINISHED'",
                              order_by=["attributes.start_time DESC"], max_results=1)
    return hits[0].info.run_id if hits else None


def execute(jobs: Sequence[Job], base: Sequence[str], experiment: str) -> tuple[str, str]:
    """Run every job in order under one MLflow parent run; returns ``(tracking URI, parent run id)``."""
    from omegaconf import OmegaConf

    from wat.config import compose_config
    from wat.run import prepare, run
    from wat.tracking import experiment_id, mlflow_client, tracking_uri

    probe = compose_config([*base, f"tracking.experiment={experiment}"])
    uri = tracking_uri(OmegaConf.to_container(probe.tracking, resolve=True),
                       str(Path(str(probe.paths.output_dir)).expanduser().resolve()))
    client = mlflow_client(uri)
    parent = client.create_run(experiment_id(client, experiment), run_name=f"reproduce {experiment}",
                               tags={"kind": "reproduce", "overrides": " ".join(base)[:5000]}).info.run_id
    t0, trained = time.time(), []
    try:
        for i, job in enumerate(jobs):
            if job.needs is not None and job.needs.run_id is None:
                job.status = f"skipped ({job.needs.describe()} did not finish)"
                log.error("[%d/%d] %s: %s", i + 1, len(jobs), job.describe(), job.status)
                continue
            ov = [f"{k}={v}" for k, v in job.select.items()] + [f"seed={job.seed}", f"tracking.experiment={experiment}",
                                                                *base]
            if job.needs is not None:
                ov.append(f"{job.needs_override}={job.needs.run_id}")
            job.overrides = ov
            start = time.time()
            try:
                cfg = compose_config(ov)
                run(cfg, tags={"overrides": " ".join(ov)}, parent_run_id=parent)
                job.run_id = _finished_run_id(uri, experiment, prepare(cfg)[2])
                job.status = "finished" if job.run_id else "finished (not in the MLflow store)"
            except Exception as exc:  # one failing run must not stop the others
                job.status = f"failed: {type(exc).__name__}: {exc}"
            job.seconds = time.time() - start
            if job.seconds > 1.0:
                trained.append(job.seconds)
            left = len(jobs) - i - 1
            eta = (sum(trained) / len(trained) * left) if trained else 0.0
            log.info("[%d/%d] %s: %s in %.0f s (elapsed %.1f min, ETA %.1f min)", i + 1, len(jobs), job.describe(),
                     job.status, job.seconds, (time.time() - t0) / 60, eta / 60)
    finally:
        failed = any(j.status.startswith(("failed", "skipped")) for j in jobs)
        client.set_terminated(parent, status="FAILED" if failed else "FINISHED")
    return uri, parent


def main(argv: Sequence[str] | None = None) -> int:
    """The command line (see the module docstring); returns the exit status."""
    p = argparse.ArgumentParser(prog="python -m reports.reproduce", description=__doc__.split("\n")[0])
    p.add_argument("--scale", default="default", help="a scale of reports/reproduce.yaml (smoke, default, paper)")
    p.add_argument("--out", default="reports_out", help="output folder of the tables and figures")
    p.add_argument("--over", choices=OVER, default="eval", help="what the ± is over (see reports.build)")
    p.add_argument("--dry-run", action="store_true", help="print the runs that would be made and stop")
    p.add_argument("overrides", nargs="*", help="Hydra overrides applied to every run")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        specs, plan = load_specs(), load_plan()
        jobs = plan_jobs(specs, plan, args.scale)
    except SpecError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    sc = plan["scales"][args.scale]
    base = [*sc.get("overrides", []), *args.overrides]
    experiment = str(plan["experiment"]).format(scale=args.scale)
    log.info("scale %s (%s): %d runs on %s, seeds %s, experiment %s", args.scale, sc.get("description", ""),
             len(jobs), ", ".join(sc["datasets"]), sc["seeds"], experiment)
    if args.dry_run:
        for j in jobs:
            print(j.describe() + ("" if j.needs is None else f"  (after {j.needs.describe()})"))
        return 0
    start = time.time()
    uri, _ = execute(jobs, base, experiment)
    runs, dropped = one_per_seed(load_runs(uri, experiment))
    for line in dropped:
        log.warning("%s", line)
    tables = build_all(specs, runs, sc["datasets"], args.over, 0, plan["tables"])
    from reports.figures import draw_all

    out = Path(args.out)
    write_outputs(tables, specs, args.over, out, missing_commands(tables, runs),
                  lambda folder: draw_all(runs, uri, specs, folder, sc["datasets"]))
    pd.DataFrame([{"run": j.describe(), "status": j.status, "seconds": round(j.seconds, 1), "run_id": j.run_id}
                  for j in jobs]).to_csv(out / "timings.csv", index=False)
    failed = [j for j in jobs if not j.status.startswith("finished")]
    log.info("reproduce %s: %d runs, %d not finished, %.1f min in all; tables and figures in %s", args.scale,
             len(jobs), len(failed), (time.time() - start) / 60, out)
    for j in failed:
        log.error("%s: %s", j.describe(), j.status)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
