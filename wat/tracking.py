"""Experiment tracking: a small ``Tracker`` interface, its MLflow implementation, and a no-op one.

The trainer and the entry point receive a tracker object; within ``wat`` no other module imports
MLflow, and it is imported lazily (about 1.5 s) only when a tracker is actually opened. (Outside
``wat``, MLflow is read by the DLow stage-1 loader, the sweeps' parent/child runs and the reports.)

Default store: a sqlite database at an absolute path under ``paths.output_dir`` (MLflow 3.18 refuses
the old file store, and a relative URI would follow Hydra's run directory). ``MLFLOW_TRACKING_URI``
or ``tracking.uri`` override it. A Hydra multirun groups its jobs under one parent run created by
:class:`MultirunParentCallback` (the parent id travels to every job, joblib workers included,
through the ``WAT_MLFLOW_PARENT_RUN_ID`` environment variable).
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Protocol

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from wat.files import exclusive

PARENT_ENV = "WAT_MLFLOW_PARENT_RUN_ID"

log = logging.getLogger("wat.tracking")

IDENTITY = ("data_sha256", "evaluator_sha256")
"""The tags (and ``identity.json`` keys) that say what a run's numbers were computed from, beyond its config
hash: the SHA-256 of the data files it read and of its evaluator (classifier and GT statistics,
:func:`wat.run.run_identity`). A run is reused, resumed, fetched or copied only when both equal the
requesting run's; per-file digests ``data_sha256_<split>`` go with them and name the file that differs."""


def identity_mismatch(have: Mapping[str, Any] | None, want: Mapping[str, Any]) -> str:
    """What differs between the identity recorded in ``have`` (a run's tags, ``identity.json``) and ``want``.

    Returns:
        ``""`` when both :data:`IDENTITY` hashes are equal, else one phrase naming each differing hash
        (recorded -> now, 12 hex digits) and the data files that differ; a record without the hashes
        (made before runs had them) never matches.
    """
    have = have or {}
    if not any(have.get(k) for k in IDENTITY):
        return "it records no data_sha256 / evaluator_sha256 (made before runs recorded them)"
    out = []
    for key in IDENTITY:
        if have.get(key) != want.get(key):
            files = sorted(k[len(key) + 1:] for k in {*have, *want}
                           if k.startswith(key + "_") and have.get(k) != want.get(k))
            out.append(f"{key} {str(have.get(key) or 'none')[:12]} -> {str(want.get(key))[:12]}"
                       + (f" ({', '.join(files)} file{'s' * (len(files) > 1)})" if files else ""))
    return "; ".join(out)


def matching_runs(runs: Sequence[Any], identity: Mapping[str, Any], what: str) -> list[Any]:
    """The runs of ``runs`` whose tags record ``identity`` (:func:`identity_mismatch`), in order.

    The others are not used: one log line names the newest of them (the first), what differs, and
    how many there are; ``what`` says what was not done with them (e.g. ``copied``).
    """
    kept, skipped = [], []
    for r in runs:
        (skipped if identity_mismatch(r.data.tags, identity) else kept).append(r)
    if skipped:
        r = skipped[0]
        log.info("config %s: MLflow run %s%s not %s: %s", r.data.tags.get("config_hash", "?"), r.info.run_id,
                 f" and {len(skipped) - 1} more" if len(skipped) > 1 else "", what,
                 identity_mismatch(r.data.tags, identity))
    return kept


class Tracker(Protocol):
    """What the trainer and the entry point need from a tracking backend."""

    run_id: str | None

    def log_params(self, params: Mapping[str, Any]) -> None:
        """Log flat ``key -> value`` parameters."""

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        """Log several metrics in one call (one batched request)."""

    def log_text(self, text: str, name: str) -> None:
        """Store ``text`` as an artifact file ``name``."""

    def log_artifact(self, path: str | Path) -> None:
        """Store a local file as an artifact."""

    def log_checkpoint(self, path: str | Path) -> None:
        """Store the training checkpoint ``path`` where another machine can resume from it (if sharing is on)."""


def tracking_uri(tracking: Mapping[str, Any], output_dir: str) -> str:
    """The MLflow URI: ``MLFLOW_TRACKING_URI``, else ``tracking.uri``, else sqlite under ``output_dir``."""
    env = os.environ.get("MLFLOW_TRACKING_URI")
    if env:
        return env
    if tracking.get("uri"):
        return str(tracking["uri"])
    return "sqlite:///" + str(Path(output_dir).expanduser().resolve() / "mlflow.db")


def shares_files(tracking: Mapping[str, Any], uri: str) -> bool:
    """``tracking.share``: true, false, or ``auto`` = the store ``uri`` is a tracking server (``http(s)://``).

    Sharing puts what another machine needs into the store: every checkpoint of a run (artifact
    ``checkpoint/last.pt``, so a retry elsewhere resumes it) and the trained evaluation classifiers
    (:class:`FileShare`). A local sqlite store is on this machine's disk already: ``auto`` leaves it off.
    """
    share = tracking["share"]
    if share == "auto":
        return uri.startswith(("http://", "https://"))
    if not isinstance(share, bool):
        from wat.errors import DataError

        raise DataError(f"tracking.share: {share!r}; use true, false or auto")
    return share


CHECKPOINT_ARTIFACT = "checkpoint"
"""Artifact folder of the checkpoint a running training logs every ``checkpoint_every`` epochs (sharing on)."""


def fetch_checkpoint(client: Any, experiment: str, config_hash: str, dest: Path, *, finished: bool,
                     identity: Mapping[str, Any]) -> str | None:
    """Download a checkpoint of ``config_hash`` from the store to ``dest`` (written atomically).

    ``finished=False``: the newest run that did not finish (RUNNING on a dead machine, FAILED, KILLED)
    with the artifact ``checkpoint/<name>`` (logged while it trained, :func:`shares_files`), to resume
    it. ``finished=True``: the newest FINISHED run's final ``<name>``, to evaluate it. ``<name>`` is
    ``dest``'s file name. Only runs of the same data and evaluator count (:data:`IDENTITY` tags equal
    to ``identity``'s; :func:`matching_runs`).

    Returns:
        The run id it came from, or None if no such run has the artifact.
    """
    import shutil
    import tempfile

    from wat.files import atomic_write

    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        return None
    status = "= 'FINISHED'" if finished else "!= 'FINISHED'"
    runs = client.search_runs([exp.experiment_id], f"tags.config_hash = '{config_hash}' and attributes.status {status}",
                              order_by=["attributes.start_time DESC"], max_results=100)
    folder = "" if finished else CHECKPOINT_ARTIFACT
    path = f"{folder}/{dest.name}" if folder else dest.name
    for run in matching_runs(runs, identity, "fetched"):
        if not any(a.path == path for a in client.list_artifacts(run.info.run_id, folder or None)):
            continue
        with tempfile.TemporaryDirectory() as tmp, _quiet_artifacts():
            got = client.download_artifacts(run.info.run_id, path, tmp)
            dest.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(dest, lambda f, got=got: shutil.copyfile(got, f))
        return run.info.run_id
    return None


SHARED_EXPERIMENT = "wat-shared-files"
"""The MLflow experiment holding files shared between machines (one run per key, tag ``shared_key``)."""


class FileShare:
    """Files kept in the MLflow store under a key, for other machines (e.g. a trained evaluation classifier).

    Each key is a FINISHED run of :data:`SHARED_EXPERIMENT` tagged ``shared_key``; its artifacts are the
    files. Two machines that put the same key at once leave two runs; :meth:`fetch` takes the oldest.
    """

    def __init__(self, client: Any) -> None:
        self.client = client

    def fetch(self, key: str, dest: Path) -> bool:
        """Download the files of ``key`` into the folder ``dest`` (each written atomically); False if none."""
        import shutil
        import tempfile

        from wat.files import atomic_write

        exp = self.client.get_experiment_by_name(SHARED_EXPERIMENT)
        if exp is None:
            return False
        runs = self.client.search_runs([exp.experiment_id], f"tags.shared_key = '{key}' and attributes.status = "
                                       "'FINISHED'", order_by=["attributes.start_time ASC"], max_results=1)
        if not runs:
            return False
        dest.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory() as tmp, _quiet_artifacts():
            folder = Path(self.client.download_artifacts(runs[0].info.run_id, "", tmp))
            for f in sorted(folder.iterdir()):
                atomic_write(dest / f.name, lambda out, f=f: shutil.copyfile(f, out))
        return True

    def put(self, key: str, files: list[Path]) -> str:
        """Store ``files`` under ``key``; returns the run id."""
        exp_id = experiment_id(self.client, SHARED_EXPERIMENT)
        run_id = self.client.create_run(exp_id, run_name=key, tags={"shared_key": key}).info.run_id
        with _quiet_artifacts():
            for f in files:
                self.client.log_artifact(run_id, str(f))
        self.client.set_terminated(run_id, status="FINISHED")
        return run_id


def file_share(tracking: Mapping[str, Any], output_dir: str) -> FileShare | None:
    """The store's :class:`FileShare` when tracking is on and shares files (:func:`shares_files`), else None."""
    if not tracking["enabled"]:
        return None
    uri = tracking_uri(tracking, output_dir)
    return FileShare(mlflow_client(uri)) if shares_files(tracking, uri) else None


@contextmanager
def _quiet_artifacts() -> Iterator[None]:
    """No MLflow progress bar on stderr while a few files move."""
    before = os.environ.get("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR")
    os.environ["MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR"] = "false"
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", None)
        else:
            os.environ["MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR"] = before


def mlflow_client(uri: str) -> Any:
    """An ``MlflowClient`` on ``uri`` (MLflow is imported here, lazily: about 1.5 s).

    Opening a new sqlite store creates (and migrates) its schema, which two processes must not do at
    once: for ``sqlite:///`` URIs the client is opened under a lock beside the database
    (``<db>.lock``), so parallel jobs on one machine create the schema once and the others reuse it.
    """
    import logging

    from mlflow.tracking import MlflowClient

    logging.getLogger("mlflow.store.db.utils").setLevel(logging.WARNING)  # no "Creating initial ... tables" lines
    if uri.startswith("sqlite:///"):
        with exclusive(uri[len("sqlite:///"):] + ".lock"):
            return MlflowClient(uri)
    return MlflowClient(uri)


def artifact_location(uri: str) -> str | None:
    """Where a new experiment of the store ``uri`` keeps its artifacts.

    A sqlite store keeps them beside its database, in ``<db folder>/mlartifacts`` (MLflow's default
    would be ``./mlruns`` under whatever directory the command runs from); a tracking server decides
    itself (None).
    """
    if uri.startswith("sqlite:///"):
        return (Path(uri[len("sqlite:///"):]).parent / "mlartifacts").as_uri()
    return None


def experiment_id(client: Any, name: str) -> str:
    """Id of the experiment ``name`` in the client's store, created if missing (no global MLflow state).

    A new experiment of a sqlite store keeps its artifacts beside the database (:func:`artifact_location`).
    """
    exp = client.get_experiment_by_name(name)
    if exp is not None:
        return exp.experiment_id
    try:
        return client.create_experiment(name, artifact_location=artifact_location(str(client.tracking_uri)))
    except Exception:  # created concurrently by another process
        return client.get_experiment_by_name(name).experiment_id


def finished_runs(client: Any, config_hash: str, experiment_ids: list[str] | None = None, *,
                  identity: Mapping[str, Any]) -> list[Any]:
    """FINISHED runs tagged ``config_hash`` (newest first) in ``experiment_ids`` (None: every active experiment).

    Runs tagged ``cached`` (pointers to another run, :func:`wat.run.record_finished`) are left out, and so
    are runs of other data or another evaluator than ``identity``'s (:func:`matching_runs`, one log line).
    """
    if experiment_ids is None:
        experiment_ids = [e.experiment_id for e in client.search_experiments()]
    if not experiment_ids:
        return []
    runs = client.search_runs(experiment_ids, f"tags.config_hash = '{config_hash}' and attributes.status = 'FINISHED'",
                              order_by=["attributes.start_time DESC"], max_results=1000)
    own = [r for r in runs if r.data.tags.get("cached") != "true"]  # a pointer to a run holds no files of its own
    return matching_runs(own, identity, "reused or copied")


COPY_DROPS = ("mlflow.parentRunId", "mlflow.runName", "kind", "study", "trial", "optuna_state", "cached", "note")
"""Tags of a run that :func:`copy_run` does not carry over (where and as what it was run the first time)."""


def copy_run(client: Any, source: Any, experiment: str, tags: Mapping[str, str]) -> str:
    """Copy the finished run ``source`` into the experiment id ``experiment``; returns the new run's id.

    The copy has the source's params, every metric's complete history (values, steps, timestamps),
    its artifacts, and its start and end times; its tags are the source's (less :data:`COPY_DROPS`)
    updated with ``tags`` (except ``git_sha``: the commit that trained it), plus
    ``copied_from_run_id`` and ``copied_from_experiment``. MLflow cannot list one run in two
    experiments, so a copy is how a finished configuration appears in another experiment's tables.

    Raises:
        ValueError: ``tags`` name other data or another evaluator than ``source``'s (:data:`IDENTITY`): its
            numbers are not this request's (callers pick sources with :func:`finished_runs`).
    """
    import tempfile

    from mlflow.entities import Metric, Param

    src_id = source.info.run_id
    differs = identity_mismatch(source.data.tags, tags)
    if differs:
        raise ValueError(f"MLflow run {src_id} not copied: {differs}")
    kept = {k: v for k, v in source.data.tags.items() if k not in COPY_DROPS and not k.startswith("mlflow.")}
    name = tags.get("mlflow.runName") or source.info.run_name
    new_tags = {**kept, **tags, "git_sha": kept.get("git_sha", tags.get("git_sha", "unknown")),
                "copied_from_run_id": src_id,
                "copied_from_experiment": client.get_experiment(source.info.experiment_id).name,
                "mlflow.runName": name}
    run_id = client.create_run(experiment, start_time=source.info.start_time, tags=new_tags,
                               run_name=name).info.run_id
    params = [Param(k, v) for k, v in source.data.params.items()]
    for i in range(0, len(params), 100):
        client.log_batch(run_id, params=params[i : i + 100])
    metrics = [Metric(m.key, m.value, m.timestamp, m.step) for key in source.data.metrics
               for m in client.get_metric_history(src_id, key)]
    for i in range(0, len(metrics), 1000):
        client.log_batch(run_id, metrics=metrics[i : i + 1000])
    with tempfile.TemporaryDirectory() as tmp, _quiet_artifacts():
        if client.list_artifacts(src_id):
            client.log_artifacts(run_id, client.download_artifacts(src_id, "", tmp))
    client.set_terminated(run_id, status="FINISHED", end_time=source.info.end_time)
    return run_id


def flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Flatten nested mappings into dotted keys (lists become their string form)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


class NullTracker:
    """Tracks nothing (``tracking=none``); a context manager like :class:`MLflowTracker`."""

    run_id: str | None = None

    def __enter__(self) -> NullTracker:
        return self

    def __exit__(self, *exc: Any) -> None:
        pass

    def log_params(self, params: Mapping[str, Any]) -> None:  # noqa: D102
        pass

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:  # noqa: D102
        pass

    def log_text(self, text: str, name: str) -> None:  # noqa: D102
        pass

    def log_artifact(self, path: str | Path) -> None:  # noqa: D102
        pass

    def log_checkpoint(self, path: str | Path) -> None:  # noqa: D102
        pass


class MLflowTracker:
    """One MLflow run, used as a context manager: an exception inside marks the run FAILED.

    Args:
        uri: tracking URI.
        experiment: experiment name (created if missing).
        run_name: display name of the run.
        tags: run tags (``dataset``, ``method``, ``backbone``, ``ablation``, ``seed``, ``config_hash``, ...).
        parent_run_id: nest under this run (None: read ``WAT_MLFLOW_PARENT_RUN_ID``, if set).
        killed_by: exception types (besides ``KeyboardInterrupt``) that end the run KILLED, not FAILED.
        resume_run_id: continue this run (set RUNNING again; its metric history goes on) if the store
            has it in ``experiment``, e.g. the run an interrupted training checkpoint belongs to;
            otherwise a new run is created.
        share: log every checkpoint as the artifact ``checkpoint/last.pt`` (:func:`shares_files`).
    """

    def __init__(self, *, uri: str, experiment: str, run_name: str, tags: Mapping[str, str],
                 parent_run_id: str | None, killed_by: tuple[type[BaseException], ...] = (),
                 resume_run_id: str | None = None, share: bool = False) -> None:
        self.uri = uri
        self.share = share
        self.experiment = experiment
        self.run_name = run_name
        self.tags = dict(tags)
        self.parent_run_id = parent_run_id or os.environ.get(PARENT_ENV) or None
        self.killed_by = (KeyboardInterrupt, *killed_by)
        self.resume_run_id = resume_run_id
        self.resumed = False
        self.run_id: str | None = None
        self._client: Any = None

    def __enter__(self) -> MLflowTracker:
        self._client = mlflow_client(self.uri)
        exp_id = experiment_id(self._client, self.experiment)
        if self.resume_run_id:
            from mlflow.exceptions import MlflowException

            try:
                old = self._client.get_run(self.resume_run_id)
            except MlflowException:  # not in this store (e.g. another tracking URI): a new run
                old = None
            if old is not None and old.info.experiment_id == exp_id:
                self._client.update_run(self.resume_run_id, status="RUNNING")
                self.run_id, self.resumed = self.resume_run_id, True
                return self
        tags = dict(self.tags)
        if self.parent_run_id:
            tags["mlflow.parentRunId"] = self.parent_run_id
        tags["mlflow.runName"] = self.run_name
        run = self._client.create_run(exp_id, tags=tags, run_name=self.run_name)
        self.run_id = run.info.run_id
        return self

    @classmethod
    def attach(cls, client: Any, run_id: str, *, resumed: bool) -> MLflowTracker:
        """A tracker logging into the existing run ``run_id`` (no context: the caller ends the run).

        ``resumed``: the run may already hold params (only new keys are logged then).
        """
        tracker = cls(uri=str(client.tracking_uri), experiment="", run_name="", tags={}, parent_run_id=None)
        tracker._client, tracker.run_id, tracker.resumed = client, run_id, resumed
        return tracker

    def __exit__(self, exc_type: type | None, exc: BaseException | None, tb: Any) -> None:
        status = "FINISHED" if exc_type is None else "KILLED" if issubclass(exc_type, self.killed_by) else "FAILED"
        if exc is not None:
            self._client.set_tag(self.run_id, "error", f"{exc_type.__name__}: {exc}"[:5000])
        self._client.set_terminated(self.run_id, status=status)

    def log_params(self, params: Mapping[str, Any]) -> None:
        """Log params in batches of 100 (MLflow's per-request limit); values truncated to 6000 chars.

        A resumed run keeps the params it has (MLflow forbids changing one) and gets only new keys.
        """
        from mlflow.entities import Param

        have = self._client.get_run(self.run_id).data.params if self.resumed else {}
        items = [Param(k[:250], str(v)[:6000]) for k, v in params.items() if k[:250] not in have]
        for i in range(0, len(items), 100):
            self._client.log_batch(self.run_id, params=items[i : i + 100])

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        """All metrics of one step in a single ``log_batch`` request."""
        from mlflow.entities import Metric

        ts = int(time.time() * 1000)
        items = [Metric(k, float(v), ts, step or 0) for k, v in metrics.items()]
        for i in range(0, len(items), 1000):
            self._client.log_batch(self.run_id, metrics=items[i : i + 1000])

    def log_text(self, text: str, name: str) -> None:  # noqa: D102
        self._client.log_text(self.run_id, text, name)

    def log_artifact(self, path: str | Path) -> None:  # noqa: D102
        self._client.log_artifact(self.run_id, str(path))

    def log_checkpoint(self, path: str | Path) -> None:  # noqa: D102
        if self.share:
            with _quiet_artifacts():
                self._client.log_artifact(self.run_id, str(path), CHECKPOINT_ARTIFACT)


_OPEN_PARENTS: dict[str, Any] = {}
"""Multirun parent runs of this process not ended yet: run id -> client (see :func:`end_open_parents`)."""


def end_open_parents(status: str) -> None:
    """End this process's open multirun parent runs with ``status`` (FAILED, KILLED).

    Hydra calls ``on_multirun_end`` only when every job succeeded; ``python -m wat.run`` calls this
    when a multirun stops otherwise (a failed job, Ctrl-C, SIGTERM), so no parent is left RUNNING.
    """
    for run_id, client in list(_OPEN_PARENTS.items()):
        client.set_terminated(run_id, status=status)
        del _OPEN_PARENTS[run_id]
    os.environ.pop(PARENT_ENV, None)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread by :func:`sigterm_as_interrupt`: handled as Ctrl-C is (runs end KILLED)."""


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM raises :class:`Terminated` (a ``KeyboardInterrupt``) in the main thread.

    So a run stopped by ``kill``, a scheduler's time limit or a pre-emption ends its MLflow run KILLED
    (not left RUNNING) and keeps its last checkpoint for the resume. A no-op outside the main thread.
    """
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        raise Terminated("SIGTERM")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextmanager
def signals_deferred() -> Iterator[None]:
    """Within the block, SIGINT and SIGTERM are held, then delivered at its end to the usual handlers.

    For what must happen together or not at all: the trainer writes an epoch's checkpoint and logs that
    epoch inside it, so an interrupted run never resumes after an epoch it did not log (a gap in the
    metric history) nor logs an epoch twice. A no-op outside the main thread.
    """
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[int] = []
    previous = {s: signal.signal(s, lambda signum, frame: held.append(signum)) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if held:
            signal.raise_signal(held[0])


class MultirunParentCallback(Callback):
    """Hydra callback: one MLflow parent run per multirun, every job nested under it.

    ``on_multirun_start`` creates the store schema once (avoiding the sqlite first-use race between
    parallel workers) and the parent run, and exports its id; ``on_multirun_end`` (every job
    succeeded) ends it FINISHED; a multirun that stops otherwise ends it FAILED or KILLED
    (:func:`end_open_parents`).
    """

    def __init__(self) -> None:
        self._client: Any = None
        self._run_id: str | None = None

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:  # noqa: D102
        tracking = OmegaConf.to_container(config.tracking, resolve=True)
        if not tracking.get("enabled"):
            return
        uri = tracking_uri(tracking, str(config.paths.output_dir))
        self._client = mlflow_client(uri)
        exp_id = experiment_id(self._client, tracking["experiment"])  # creates the schema once, before workers
        overrides = " ".join(config.hydra.overrides.task) if "hydra" in config else ""
        run = self._client.create_run(exp_id, run_name=f"multirun {time.strftime('%Y-%m-%d %H:%M:%S')}",
                                      tags={"kind": "multirun", "overrides": overrides[:5000]})
        self._run_id = run.info.run_id
        _OPEN_PARENTS[self._run_id] = self._client
        os.environ[PARENT_ENV] = self._run_id

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:  # noqa: D102
        if self._run_id is not None and self._run_id in _OPEN_PARENTS:
            self._client.set_terminated(self._run_id, status="FINISHED")
            del _OPEN_PARENTS[self._run_id]
            os.environ.pop(PARENT_ENV, None)
