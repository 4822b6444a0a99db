"""The Optuna side of a sweep: storage, study creation and resume, the trial budget, the worker loop.

Budget. Before any worker starts, the coordinator tops the study up with WAITING trials so that
it holds exactly ``n_trials`` counted trials (finished, running or waiting). Workers only *claim*
WAITING trials (``set_trial_state_values(RUNNING)`` succeeds for exactly one claimant, on a journal
file and on a database alike) and stop when none is left, so N workers on one machine, or several
machines on one database, never run more than the budget.

Resume. Re-running the command loads the study, checks that it was made from the same search space,
objectives and base config (same config hash), then:

* a RUNNING trial whose worker (``host:pid``, a user attribute) is dead on this host, or any
  RUNNING trial with ``--fail-running``, is marked FAIL with the user attribute ``interrupted``;
  so is a trial stopped by Ctrl-C. Interrupted trials do not count towards the budget: each is
  retried once with the same parameters (user attribute ``retry_of``), and since a run's
  directory is named by its config hash, the retry resumes the killed training from its last
  checkpoint;
* every other trial counts, so raising ``--n-trials`` adds exactly the missing trials.
"""

from __future__ import annotations

import json
import logging
import math
import os
import socket
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

import optuna
from optuna.distributions import BaseDistribution, CategoricalDistribution, FloatDistribution, distribution_to_json
from optuna.exceptions import UpdateFinishedTrialError
from optuna.trial import FrozenTrial, Trial, TrialState

from sweeps.compose import TRIAL_ONLY, compose, trial_overrides
from sweeps.mlflow_runs import record_trial
from sweeps.optuna_sampler import make_optuna_sampler
from sweeps.spec import Spec, SweepError, make_pruner
from wat.tracking import mlflow_client

log = logging.getLogger("sweeps")

STALE_AFTER_S = 120.0  # a RUNNING trial with no worker attribute this old was claimed by a dead worker


@dataclass(frozen=True)
class Context:
    """Everything a worker process needs (picklable: it crosses a ``spawn``).

    Attributes:
        spec: the study spec.
        study: the study name.
        storage: journal file path or database URL.
        cli: the command line's Hydra overrides.
        n_trials: the budget (for progress lines).
        workers: worker processes on this machine.
        mlflow_uri: tracking URI (None: tracking disabled).
        experiment_id: MLflow experiment of the study.
        parent_run_id: the study's MLflow parent run.
    """

    spec: Spec
    study: str
    storage: str
    cli: tuple[str, ...]
    n_trials: int
    workers: int
    mlflow_uri: str | None
    experiment_id: str | None
    parent_run_id: str | None


def open_storage(url: str) -> optuna.storages.BaseStorage:
    """A database URL (``sqlite:///``, ``postgresql+psycopg2://``, ...) or a journal file path."""
    if "://" in url:
        kwargs = {"connect_args": {"timeout": 60}} if url.startswith("sqlite") else {}
        try:
            return optuna.storages.RDBStorage(url, engine_kwargs=kwargs)
        except Exception as exc:  # driver missing, server unreachable, bad URL
            from sweeps.compose import one_line

            raise SweepError(f"storage {display_url(url)}: {one_line(exc)}") from None
    from optuna.storages.journal import JournalFileBackend, JournalStorage

    return JournalStorage(JournalFileBackend(url))


def display_url(url: str) -> str:
    """``url`` with any password masked (for logs and MLflow tags)."""
    if "://" not in url:
        return url
    from sqlalchemy.engine import make_url

    try:
        return make_url(url).render_as_string(hide_password=True)
    except Exception:
        return url.split("://", 1)[0] + "://***"


def space_fingerprint(spec: Spec) -> str:
    """JSON of the search space and objectives: a resumed study must have the same ones."""
    return json.dumps({"space": {p.name: [p.path, distribution_to_json(p.distribution)] for p in spec.space},
                       "objectives": [[o.metric, o.direction] for o in spec.objectives]}, sort_keys=True)


def create_or_load(storage: optuna.storages.BaseStorage, name: str, spec: Spec, base_hash: str,
                   overrides: Sequence[str]) -> tuple[optuna.Study, bool]:
    """Create the study (or load it, checking it is the same study). Returns ``(study, created)``."""
    try:
        study = optuna.load_study(study_name=name, storage=storage)
        created = False
    except KeyError:
        study = optuna.create_study(study_name=name, storage=storage, directions=spec.directions,
                                    load_if_exists=True)
        created = "space" not in study.user_attrs
    if created:
        study.set_user_attr("space", space_fingerprint(spec))
        study.set_user_attr("base_config_hash", base_hash)
        study.set_user_attr("overrides", list(overrides))
    attrs = study.user_attrs
    if [d.name.lower() for d in study.directions] != spec.directions or attrs.get("space") != space_fingerprint(spec):
        raise SweepError(f"study {name!r} in this storage has another search space or objectives than "
                         f"{spec.source}; pass --study-name NEW (or --storage) to start a new study")
    if attrs.get("base_config_hash") != base_hash:
        raise SweepError(f"study {name!r} was made from another base config (overrides {attrs.get('overrides')}, "
                         f"config {attrs.get('base_config_hash')}; now {list(overrides)}, config {base_hash}); "
                         "pass the same overrides, or --study-name NEW")
    return study, created


def worker_id() -> str:
    """``host:pid`` of this process."""
    return f"{socket.gethostname()}:{os.getpid()}"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def stale_reason(t: FrozenTrial, *, fail_running: bool, now: datetime, host: str) -> str | None:
    """Why the RUNNING trial ``t`` has no live worker (None: it may still be running)."""
    if fail_running:
        return "marked failed by --fail-running"
    worker = t.user_attrs.get("worker")
    if worker is None:
        started = t.datetime_start.astimezone(UTC) if t.datetime_start else now  # naive = local time
        return f"claimed {STALE_AFTER_S:.0f}+ s ago by a worker that never started it" \
            if (now - started).total_seconds() > STALE_AFTER_S else None
    w_host, _, pid = worker.rpartition(":")
    if w_host == host and pid.isdigit() and not _alive(int(pid)):
        return f"worker {worker} is not running"
    return None


def trial_id(storage: optuna.storages.BaseStorage, study: optuna.Study, number: int) -> int:
    """Storage id of trial ``number`` (public API only)."""
    return storage.get_trial_id_from_study_id_trial_number(storage.get_study_id_from_name(study.study_name), number)


def fail_stale(study: optuna.Study, storage: optuna.storages.BaseStorage, *, fail_running: bool,
               on_fail: Callable[[FrozenTrial, str], str | None]) -> list[int]:
    """Mark RUNNING trials without a live worker FAIL (``interrupted``); returns their numbers.

    ``on_fail(trial, reason)`` makes the trial's MLflow child FAILED and returns its run id (or None).
    """
    now, host, out = datetime.now(UTC), socket.gethostname(), []
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        reason = stale_reason(t, fail_running=fail_running, now=now, host=host)
        if reason is None:
            continue
        tid = trial_id(storage, study, t.number)
        try:
            storage.set_trial_user_attr(tid, "interrupted", reason)
            run_id = on_fail(t, reason)
            if run_id:
                storage.set_trial_user_attr(tid, "mlflow_run_id", run_id)
            storage.set_trial_state_values(tid, TrialState.FAIL)
        except UpdateFinishedTrialError:  # it finished meanwhile
            continue
        log.warning("trial %d: %s; marked FAIL (interrupted), it will be retried", t.number, reason)
        out.append(t.number)
    return out


def top_up(study: optuna.Study, n_trials: int, enqueue: Sequence[Mapping[str, Any]]) -> dict[str, int]:
    """Enqueue WAITING trials until the study holds ``n_trials`` counted trials.

    Retries of interrupted trials come first, then the spec's ``enqueue`` entries not yet in the
    study, then blank trials (the sampler chooses their parameters).

    Returns:
        ``{"counted": ..., "retries": ..., "enqueued": ..., "blank": ..., "waiting": ...}``.
    """
    trials = study.get_trials(deepcopy=False)
    retried = {t.user_attrs.get("retry_of") for t in trials}
    counted = [t for t in trials if "interrupted" not in t.user_attrs]
    queue: list[tuple[dict[str, Any], dict[str, Any], str]] = [
        (dict(t.params), {"retry_of": t.number}, "retries") for t in trials
        if t.state == TrialState.FAIL and "interrupted" in t.user_attrs and t.number not in retried]
    seen = [(t.system_attrs.get("fixed_params") or t.params) for t in trials]
    queue += [(dict(p), {}, "enqueued") for p in enqueue if dict(p) not in seen]
    missing = max(0, n_trials - len(counted))
    queue += [({}, {}, "blank")] * max(0, missing - len(queue))
    added = {"retries": 0, "enqueued": 0, "blank": 0}
    for params, attrs, kind in queue[:missing]:
        study.enqueue_trial(params, user_attrs=attrs or None)
        added[kind] += 1
    waiting = len(study.get_trials(deepcopy=False, states=(TrialState.WAITING,)))
    return {"counted": len(counted) + sum(added.values()), **added, "waiting": waiting}


def claim(study: optuna.Study, storage: optuna.storages.BaseStorage) -> Trial | None:
    """Atomically take one WAITING trial (None when the budget is used up)."""
    for t in study.get_trials(deepcopy=False, states=(TrialState.WAITING,)):
        tid = trial_id(storage, study, t.number)
        try:
            if storage.set_trial_state_values(tid, state=TrialState.RUNNING):
                return Trial(study, tid)
        except UpdateFinishedTrialError:
            continue
    return None


def suggest(trial: Trial, name: str, dist: BaseDistribution) -> Any:
    """``trial.suggest_*`` for one distribution of the spec."""
    if isinstance(dist, CategoricalDistribution):
        return trial.suggest_categorical(name, dist.choices)
    if isinstance(dist, FloatDistribution):
        return trial.suggest_float(name, dist.low, dist.high, log=dist.log, step=dist.step)
    return trial.suggest_int(name, dist.low, dist.high, log=dist.log, step=dist.step)


def objective_values(spec: Spec, metrics: Mapping[str, float]) -> list[float]:
    """The objectives' values in a run's metrics (ValueError if one is missing or not finite)."""
    out = []
    for o in spec.objectives:
        if o.metric not in metrics:
            raise ValueError(f"objective {o.metric!r} is not in the run's metrics ({', '.join(sorted(metrics))})")
        v = float(metrics[o.metric])
        if not math.isfinite(v):
            raise ValueError(f"objective {o.metric} is {v}")
        out.append(v)
    return out


def pruning_callback(spec: Spec, trial: Trial) -> Callable[[int, Mapping[str, float]], None]:
    """``run``'s epoch callback: report the intermediate metric and raise ``TrialPruned`` when told.

    The value is reported in the study's direction (negated when the intermediate's direction is
    not the objective's), which is how Optuna's pruners compare trials. A multi-objective study
    reports nothing (Optuna cannot prune it).
    """
    inter = spec.intermediate
    sign = 1.0 if inter is None or inter.direction == spec.objectives[0].direction else -1.0

    def callback(epoch: int, metrics: Mapping[str, float]) -> None:
        if inter is None or spec.multi_objective or inter.metric not in metrics:
            return
        trial.report(sign * float(metrics[inter.metric]), epoch)
        if trial.should_prune():
            trial.set_user_attr("pruned_at_epoch", epoch)
            raise optuna.TrialPruned(f"pruned at epoch {epoch} ({inter.metric} {metrics[inter.metric]:.4g})")

    return callback


def wait_for_twins(study: optuna.Study, trial: Trial, params: Mapping[str, Any]) -> None:
    """Wait while an earlier RUNNING trial with the same parameters trains (same config, same run dir)."""
    host, said = socket.gethostname(), False
    while True:
        now = datetime.now(UTC)
        twins = [t.number for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
                 if t.number < trial.number and (t.system_attrs.get("fixed_params") or t.params) == dict(params)
                 and stale_reason(t, fail_running=False, now=now, host=host) is None]
        if not twins:
            return
        if not said:
            log.info("trial %d: same parameters as running trial %d; waiting for it", trial.number, twins[0])
            said = True
        time.sleep(0.5)


def progress(trials: Sequence[FrozenTrial], n_trials: int, workers: int) -> str:
    """``k/n finished, ETA ~s`` from the counted finished trials' mean duration."""
    done = [t for t in trials if t.state.is_finished() and "interrupted" not in t.user_attrs]
    secs = [(t.datetime_complete - t.datetime_start).total_seconds() for t in done
            if t.datetime_complete and t.datetime_start]
    left = max(0, n_trials - len(done))
    eta = f", ETA ~{sum(secs) / len(secs) * math.ceil(left / max(workers, 1)):.0f} s" if secs and left else ""
    return f"{len(done)}/{n_trials} finished{eta}"


def _fmt(params: Mapping[str, Any]) -> str:
    return ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in params.items())


def run_trial(ctx: Context, study: optuna.Study, trial: Trial, client: Any) -> TrialState:
    """Run one claimed trial: compose, ``wat.run.run``, tell Optuna, make MLflow agree. Never raises
    (except ``KeyboardInterrupt``, after marking the trial FAIL / interrupted)."""
    from wat.run import run

    spec, number, t0 = ctx.spec, trial.number, time.perf_counter()
    trial.set_user_attr("worker", worker_id())
    params = {p.name: suggest(trial, p.name, p.distribution) for p in spec.space}
    started = sum(t.state != TrialState.WAITING and "interrupted" not in t.user_attrs
                  for t in study.get_trials(deepcopy=False))
    log.info("trial %d start: %s [%d/%d started]", number, _fmt(params), started, ctx.n_trials)
    state, values, metrics, tags, error, ran = TrialState.FAIL, None, {}, {}, None, False
    try:
        wait_for_twins(study, trial, params)
        overrides = trial_overrides(spec, ctx.cli, params)
        trial.set_user_attr("overrides", overrides)
        cfg, _ = compose([*overrides, *TRIAL_ONLY])
        metrics = run(cfg, [pruning_callback(spec, trial)], tags={"kind": "trial", "study": ctx.study,
                                                                    "trial": str(number)},
                      parent_run_id=ctx.parent_run_id, killed_by=(optuna.TrialPruned,))
        ran = True
        values = objective_values(spec, metrics)
        state = TrialState.COMPLETE
    except optuna.TrialPruned as exc:
        state, tags["pruned"] = TrialState.PRUNED, str(exc)
    except KeyboardInterrupt:
        trial.set_user_attr("interrupted", "KeyboardInterrupt")
        error = "KeyboardInterrupt"
        raise
    except Exception as exc:  # a failed trial must not stop the study
        error = f"{type(exc).__name__}: {exc}"
        log.warning("trial %d failed: %s", number, error)
    finally:
        secs = time.perf_counter() - t0
        if error:
            trial.set_user_attr("error", error[:2000])
            tags["error"] = error
        if client is not None:
            created = ({"cached": "true", "note": "the same config had already finished: run() returned its "
                        "stored metrics.json without training"} if ran else
                       {"note": "the trial failed before a training run was opened"})
            try:
                run_id = record_trial(client, ctx.experiment_id, ctx.parent_run_id, study=ctx.study, number=number,
                                      state=state.name, params=params, metrics=metrics, tags=tags,
                                      created_tags=created)
                trial.set_user_attr("mlflow_run_id", run_id)
            except Exception as exc:  # tracking trouble must not leave the trial RUNNING
                log.warning("trial %d: MLflow bookkeeping failed: %s", number, exc)
        trial.set_user_attr("seconds", round(secs, 3))
        if state == TrialState.COMPLETE:
            study.tell(trial, values)
        else:
            study.tell(trial, state=state)
        shown = ", ".join(f"{o.metric} {v:.4g}" for o, v in zip(spec.objectives, values, strict=True)) \
            if values else (tags.get("pruned") or error or "")
        log.info("trial %d %s in %.1f s: %s | %s", number, state.name, secs, shown,
                 progress(study.get_trials(deepcopy=False), ctx.n_trials, ctx.workers))
    return state


def test_selected(study: optuna.Study, spec: Spec, trials: Sequence[FrozenTrial], client: Any,
                  parent_run_id: str | None, out_dir: Any) -> dict[int, dict[str, float]]:
    """Evaluate the selected ``trials`` on the test split, once each; returns ``{trial number: test metrics}``.

    The selection (best trial, or the Pareto front) is made on validation metrics only; the test split
    is then evaluated for those trials alone, from the checkpoints their runs left
    (:func:`wat.run.evaluate_finished`), and never feeds back into the study. The scores are kept as
    the study user attribute ``test_trial_<n>`` (a resumed study does not test a trial again) and
    logged on the study's parent run as ``test_<metric>`` at step ``<n>``, with the figure samples as
    the artifact ``trial_<n>/eval_samples.npz``.
    """
    from mlflow.entities import Metric, RunTag

    from wat.run import SAMPLES, evaluate_finished

    out: dict[int, dict[str, float]] = {}
    for t in trials:
        key = f"test_trial_{t.number}"
        if key in study.user_attrs:
            out[t.number] = dict(study.user_attrs[key])
            continue
        log.info("trial %d: evaluating the test split (selected on the validation split)", t.number)
        cfg, _ = compose([*t.user_attrs["overrides"], *TRIAL_ONLY])
        samples = out_dir / f"trial_{t.number}_{SAMPLES}"
        scores = {k: float(v) for k, v in evaluate_finished(cfg, samples).items()}
        study.set_user_attr(key, scores)
        out[t.number] = scores
        if client is not None:
            ts = int(time.time() * 1000)
            items = [Metric(f"test_{k}", v, ts, t.number) for k, v in scores.items() if math.isfinite(v)]
            for i in range(0, len(items), 1000):
                client.log_batch(parent_run_id, metrics=items[i : i + 1000])
            client.log_batch(parent_run_id, tags=[RunTag("tested_trials", ",".join(map(str, sorted(out))))])
            client.log_artifact(parent_run_id, str(samples), f"trial_{t.number}")
        shown = ", ".join(f"{o.metric[4:]} {scores[o.metric[4:]]:.4g}" for o in spec.objectives
                          if o.metric[4:] in scores)
        log.info("trial %d on the test split: %s", t.number, shown)
    return out


def work(ctx: Context) -> int:
    """Claim and run trials until none is WAITING; returns how many this process ran."""
    storage = open_storage(ctx.storage)
    space = {p.name: p.distribution for p in ctx.spec.space}
    study = optuna.load_study(study_name=ctx.study, storage=storage,
                              sampler=make_optuna_sampler(ctx.spec.sampler, space),
                              pruner=make_pruner(ctx.spec.pruner, ctx.spec.multi_objective))
    client = mlflow_client(ctx.mlflow_uri) if ctx.mlflow_uri else None
    done = 0
    while (trial := claim(study, storage)) is not None:
        run_trial(ctx, study, trial, client)
        done += 1
    return done


def worker_main(ctx: Context, threads: int, level: int) -> None:
    """Entry point of a spawned worker process: logging, a share of the CPU threads, :func:`work`."""
    logging.basicConfig(level=level, format="%(asctime)s %(processName)s %(name)s %(levelname)s %(message)s")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    import torch

    torch.set_num_threads(threads)
    try:
        import numba

        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    except ImportError:  # pragma: no cover - numba is a dependency
        pass
    from wat.tracking import sigterm_as_interrupt

    try:
        with sigterm_as_interrupt():  # the coordinator forwards SIGTERM: the trial is marked interrupted
            work(ctx)
    except KeyboardInterrupt:
        raise SystemExit(130) from None
