"""Shared fixtures: tiny official-format files written by the tests themselves, and config composition."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from omegaconf import DictConfig, OmegaConf

from wat.config import CONF_DIR as _CONF_DIR
from wat.config import compose_config

CONF_DIR = str(_CONF_DIR)
FAST = ["trainer=debug", "eval=quick"]
"""Overrides of a seconds-long end-to-end run (two tiny epochs, the tiny protocol; the pinned evaluator)."""

TRAIN_CLASSIFIER = ["dataset.classifier.source=train", "dataset.classifier.seeds=[0,1]", "dataset.classifier.epochs=1",
                    "dataset.classifier.epochs_fix=0", "dataset.classifier.steps_per_epoch=2"]
"""Overrides that build a tiny two-member evaluator here (``source: train``) instead of the pinned one: for tests of
that path, and of data the pinned evaluator refuses."""


def official_clone() -> Path:
    """A clone of the official WAT repository, as a user points ``paths.official_dir`` at theirs: the
    environment's ``WAT_OFFICIAL_DIR``, else the test fixture copy ``../shared/wat-official/WAT``."""
    env = os.environ.get("WAT_OFFICIAL_DIR")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "wat-official" / "WAT"


def official_dataset_files(dataset: str) -> dict[str, Path]:
    """The official classifier files of a real dataset, found through the setting a user sets
    (``paths.official_dir``) and :func:`wat.eval_classifier.official_files`; skips where no clone is here."""
    from wat.eval_classifier import official_files

    clone = official_clone()
    if not clone.is_dir():
        pytest.skip(f"no clone of the official WAT repository at {clone} (set WAT_OFFICIAL_DIR)")
    cfg = compose_config([f"dataset={dataset}", f"paths.official_dir={clone}"])
    return official_files(OmegaConf.to_container(cfg.dataset, resolve=True))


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


@pytest.fixture(scope="module")
def single_thread() -> Iterator[None]:
    """One torch intra-op thread for a module: tiny shapes gain nothing from threads, and on a shared CPU
    they can stall for ~100x. Use with ``pytestmark = pytest.mark.usefixtures("single_thread")``."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def _np64(x: object) -> np.ndarray:
    """A float64 numpy copy of a tensor or array (detached)."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().double().numpy()  # type: ignore[union-attr]
    return np.asarray(x, dtype=np.float64)


def _paper_reconstruction(pred: object, target: object, mask: object, reduction: str) -> float:
    """Eq. 3/5/7: masked squared L2 per frame; ``pooled`` over every valid (row, frame), ``per_sequence``
    averaged per row first (a row without a valid frame counts 0)."""
    err = ((_np64(pred) - _np64(target)) ** 2).sum(axis=-1)  # (B, H)
    m = _np64(mask)
    if reduction == "pooled":
        return float((err * m).sum() / m.sum()) if m.sum() > 0 else 0.0
    rows = [float((e * w).sum() / w.sum()) if w.sum() > 0 else 0.0 for e, w in zip(err, m, strict=True)]
    return float(np.mean(rows))


def _paper_smoothness(history: object, pred: object, length: int, n_basis: int, squared: bool) -> float:
    """Eq. 4 with scipy's orthonormal DCT-II: the 2L frames around the junction minus their projection on
    the first M bases; mean per-frame residual norm (squared: paper; not squared: official code)."""
    import scipy.fft

    h, p = _np64(history), _np64(pred)
    z = np.concatenate([h[:, h.shape[1] - length:], p[:, :length]], axis=1)
    c = scipy.fft.dct(z, type=2, norm="ortho", axis=1)
    c[:, n_basis:] = 0.0
    r = np.linalg.norm(z - scipy.fft.idct(c, type=2, norm="ortho", axis=1), axis=-1)
    return float((r**2).mean() if squared else r.mean())


def _paper_last_frame(history: object, pred: object) -> float:
    """The official junction term ``mean_b ||x_N - yhat_1||`` (not squared)."""
    return float(np.linalg.norm(_np64(history)[:, -1] - _np64(pred)[:, 0], axis=-1).mean())


def _paper_kl(mu_q: object, logvar_q: object, mu_p: object | None = None, logvar_p: object | None = None
              ) -> np.ndarray:
    """Eq. 2 per row, textbook form ``sum_d log(s_p / s_q) + (s_q^2 + (mu_q - mu_p)^2) / (2 s_p^2) - 1/2``
    with ``s = exp(logvar / 2)``; ``mu_p``/``logvar_p`` None is the standard normal prior."""
    mq, lq = _np64(mu_q), _np64(logvar_q)
    mp = np.zeros_like(mq) if mu_p is None else _np64(mu_p)
    lp = np.zeros_like(lq) if logvar_p is None else _np64(logvar_p)
    sq, sp = np.exp(lq / 2), np.exp(lp / 2)
    return (np.log(sp / sq) + (sq**2 + (mq - mp) ** 2) / (2 * sp**2) - 0.5).reshape(mq.shape[0], -1).sum(axis=1)


@pytest.fixture(scope="session")
def paper_loss() -> SimpleNamespace:
    """Independent float64 numpy versions of the loss terms (paper eq. 2-7, the official last-frame term),
    written from the equations, not from ``wat.losses``: ``reconstruction``, ``smoothness``, ``last_frame``,
    ``kl`` (per row) and ``np64`` (a float64 numpy copy of a tensor)."""
    return SimpleNamespace(reconstruction=_paper_reconstruction, smoothness=_paper_smoothness,
                           last_frame=_paper_last_frame, kl=_paper_kl, np64=_np64)
