"""MLflow layout of a study: one parent run (tag ``kind=study``), one child run per trial.

The parent is found again by its tags (``kind``, ``study``, ``sweep_storage``) when a study resumes.
A trial's child is normally the run that ``wat.run.run`` opens (tags ``kind=trial``, ``study``,
``trial``, nested through ``parent_run_id``); :func:`record_trial` then adds the trial's
``sweep.<param>`` params and its Optuna state (tag ``optuna_state``) and sets the run status
(COMPLETE -> FINISHED, PRUNED -> KILLED, FAIL -> FAILED). Where ``run`` opened no run (its config
had already finished and it returned the stored metrics, or the trial failed before training) the
child is created here, so every trial has exactly one child run. Only the client API is used (no
fluent global state).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

STATUS = {"COMPLETE": "FINISHED", "PRUNED": "KILLED", "FAIL": "FAILED"}


def _quote(v: str) -> str:
    return "'" + str(v).replace("'", "\\'") + "'"


def find_runs(client: Any, exp_id: str, tags: Mapping[str, str]) -> list[Any]:
    """Runs of experiment ``exp_id`` carrying all of ``tags`` (oldest first)."""
    flt = " and ".join(f"tags.`{k}` = {_quote(v)}" for k, v in tags.items())
    runs = client.search_runs([exp_id], filter_string=flt, max_results=50000)
    return sorted(runs, key=lambda r: (r.info.start_time, r.info.run_id))


def open_parent(client: Any, exp_id: str, *, study: str, storage: str, spec_text: str,
                params: Mapping[str, str]) -> str:
    """The study's parent run (created once, set RUNNING again on resume); returns its id.

    Coordinators that start together may each create one: all of them then keep the oldest (by start
    time, then id) and each deletes its own extra, so every child nests under the same parent.
    """
    tags = {"kind": "study", "study": study, "sweep_storage": storage}
    found = find_runs(client, exp_id, tags)
    if found:
        run_id = found[0].info.run_id
        client.update_run(run_id, status="RUNNING")
        return run_id
    run = client.create_run(exp_id, run_name=f"study {study}", tags={**tags, "mlflow.runName": f"study {study}"})
    run_id = run.info.run_id
    from mlflow.entities import Param

    client.log_batch(run_id, params=[Param(k[:250], str(v)[:6000]) for k, v in params.items()])
    client.log_text(run_id, spec_text, "spec.yaml")
    oldest = find_runs(client, exp_id, tags)[0].info.run_id
    if oldest != run_id:
        client.delete_run(run_id)
        client.update_run(oldest, status="RUNNING")
    return oldest


def close_parent(client: Any, run_id: str, *, metrics: Mapping[str, float], tags: Mapping[str, str],
                 artifacts: list[str], status: str) -> None:
    """Log the study's summary numbers, tags and files on the parent and end it with ``status``."""
    from mlflow.entities import Metric, RunTag

    ts = int(time.time() * 1000)
    client.log_batch(run_id, metrics=[Metric(k, float(v), ts, 0) for k, v in metrics.items()],
                     tags=[RunTag(k, str(v)[:5000]) for k, v in tags.items()])
    for path in artifacts:
        client.log_artifact(run_id, path)
    client.set_terminated(run_id, status=status)


def record_trial(client: Any, exp_id: str, parent_id: str, *, study: str, number: int, state: str,
                 params: Mapping[str, Any], metrics: Mapping[str, float], tags: Mapping[str, str],
                 created_tags: Mapping[str, str]) -> str:
    """Make trial ``number``'s child run agree with its Optuna ``state``; returns the child's run id.

    Args:
        client: an ``MlflowClient``.
        exp_id: the experiment of the study.
        parent_id: the study's parent run.
        study: study name.
        number: trial number.
        state: ``COMPLETE``, ``PRUNED`` or ``FAIL``.
        params: the trial's parameters (logged as ``sweep.<name>``).
        metrics: logged only on a child created here (``run`` logged its own).
        tags: extra tags (``error``, ``cached``, ``pruned_at_epoch``, ...).
        created_tags: tags of a child created here (why it is created here: ``cached``, ``note``).
    """
    from mlflow.entities import Metric, Param, RunTag

    key = {"kind": "trial", "study": study, "trial": str(number), "mlflow.parentRunId": parent_id}
    runs = find_runs(client, exp_id, key)
    if runs:
        run_id = runs[-1].info.run_id
    else:
        run = client.create_run(exp_id, run_name=f"{study} #{number}", tags={**key, **created_tags})
        run_id = run.info.run_id
        ts = int(time.time() * 1000)
        client.log_batch(run_id, metrics=[Metric(k, float(v), ts, 0) for k, v in metrics.items()][:1000])
    client.update_run(run_id, name=f"{study} #{number}")
    existing = client.get_run(run_id).data.params
    new = [Param(f"sweep.{k}", str(v)) for k, v in params.items() if f"sweep.{k}" not in existing]
    client.log_batch(run_id, params=new, tags=[RunTag(k, str(v)[:5000])
                                               for k, v in {**tags, "optuna_state": state}.items()])
    client.set_terminated(run_id, status=STATUS[state])
    return run_id
