"""Shared fixtures: tiny official-format files written by the tests themselves, and config composition."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from omegaconf import DictConfig, OmegaConf

from wat.config import CONF_DIR as _CONF_DIR
from wat.config import compose_config

CONF_DIR = str(_CONF_DIR)
FAST = ["trainer=debug", "eval=quick", "dataset.classifier.epochs=1", "dataset.classifier.epochs_fix=0",
        "dataset.classifier.steps_per_epoch=2"]
"""Overrides of a seconds-long end-to-end run (two tiny epochs, the tiny protocol, a one-epoch classifier)."""


def compose_cfg(overrides: list[str]) -> DictConfig:
    """Compose the root config with ``overrides`` through Hydra's compose API (``wat.config.compose_config``)."""
    return compose_config(overrides)


def mlflow_runs(db: Path, experiment: str = "wat") -> object:
    """All runs of the sqlite store ``db`` as a DataFrame (client API: no global MLflow state between tests)."""
    import pandas as pd
    from mlflow.tracking import MlflowClient

    client = MlflowClient("sqlite:///" + str(db))
    exp = client.get_experiment_by_name(experiment)
    rows = []
    for r in client.search_runs([exp.experiment_id]):
        rows.append({"run_id": r.info.run_id, "status": r.info.status,
                     **{f"tags.{k}": v for k, v in r.data.tags.items()},
                     **{f"params.{k}": v for k, v in r.data.params.items()},
                     **{f"metrics.{k}": v for k, v in r.data.metrics.items()}})
    return pd.DataFrame(rows)


def resolved(cfg: DictConfig, key: str) -> dict:
    """A resolved plain-dict copy of ``cfg[key]``."""
    return OmegaConf.to_container(cfg[key], resolve=True)  # type: ignore[return-value]


def write_official(path: Path, data: dict, data_cand: dict) -> None:
    """Write ``data``/``data_cand`` exactly as the official preprocessed ``.npz`` (pickled objects)."""
    np.savez(path, data=np.array(data, dtype=object), data_cand=np.array(data_cand, dtype=object))


def ramp(n: int, dim: int, start: float, slope: float) -> np.ndarray:
    """``(n, dim)`` sequence whose every dim goes ``start, start + slope, ...``."""
    return (start + slope * np.arange(n, dtype=np.float32))[:, None].repeat(dim, axis=1)


@pytest.fixture
def tiny_official(tmp_path: Path) -> dict:
    """Two actions, three sequences each, 4-d poses, with hand-made candidates (arrays variant)."""
    data = {
        "a": [ramp(12, 4, 0.0, 0.1), ramp(14, 4, 0.05, 0.1), ramp(13, 4, 0.2, 0.0)],
        "b": [ramp(12, 4, 1.0, -0.1), ramp(15, 4, 0.35, 0.0), ramp(12, 4, 3.0, 0.0)],
    }
    cand = {f"{a}_{i}": {"a": np.array([0, 1, 2]), "b": np.array([1, 0, 2])} for a in data for i in range(3)}
    path = tmp_path / "tiny_train.npz"
    write_official(path, data, cand)
    return {"path": path, "data": data, "cand": cand, "dir": tmp_path}
