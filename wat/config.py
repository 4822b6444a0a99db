"""Config helpers: OmegaConf resolvers (registered by one explicit call), hashing, the ``all`` sweep keyword."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

CONF_DIR = Path(__file__).resolve().parents[1] / "conf"
"""The Hydra config tree of ``python -m wat.run`` (next to the package, editable installs)."""

# Config subtrees that do not change what a run computes (where it logs, how it prints).
NON_SEMANTIC = ("tracking", "paths", "hydra")
NON_SEMANTIC_TRAINER = ("progress", "threads", "checkpoint_every")


def register_resolvers() -> None:
    """Register the project's resolvers (idempotent). Called by the entry points and the tests.

    * ``${wat_len:list}``: the length of a list;
    * ``${wat_tracking_uri:${tracking.uri},${paths.output_dir}}``: the MLflow store a config points at
      (:func:`wat.tracking.tracking_uri`: ``MLFLOW_TRACKING_URI``, else ``tracking.uri``, else the sqlite
      default under the output directory), for config nodes that need it explicitly (DLow's stage 1).
    """
    if not OmegaConf.has_resolver("wat_len"):
        OmegaConf.register_new_resolver("wat_len", lambda x: len(x))
    if not OmegaConf.has_resolver("wat_tracking_uri"):
        from wat.tracking import tracking_uri

        OmegaConf.register_new_resolver("wat_tracking_uri",
                                        lambda uri, output_dir: tracking_uri({"uri": uri}, str(output_dir)))


def compose_config(overrides: Sequence[str], return_hydra_config: bool = False) -> DictConfig:
    """The root config composed with ``overrides`` through Hydra's compose API (no run directory).

    ``return_hydra_config`` keeps the ``hydra`` node (e.g. ``hydra.runtime.choices``, the group options).
    """
    from hydra import compose, initialize_config_dir

    register_resolvers()
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        return compose("config", overrides=list(overrides), return_hydra_config=return_hydra_config)


def config_hash(resolved: Mapping[str, Any]) -> str:
    """Hash of everything that determines a run's result (not where it logs or how it prints)."""
    sem = {k: v for k, v in resolved.items() if k not in NON_SEMANTIC}
    if isinstance(sem.get("trainer"), Mapping):
        sem["trainer"] = {k: v for k, v in sem["trainer"].items() if k not in NON_SEMANTIC_TRAINER}
    return hashlib.sha256(json.dumps(sem, sort_keys=True, default=str).encode()).hexdigest()[:12]


def expand_all(argv: Sequence[str]) -> list[str]:
    """Rewrite ``group=all`` into Hydra's ``group=glob(*)`` (Hydra has no ``all`` keyword).

    ``python -m wat.run -m ablation=all`` then sweeps every option of the ``ablation`` group.
    """
    out = []
    for a in argv:
        if not a.startswith("-") and "=" in a and a.split("=", 1)[1] == "all" and "." not in a.split("=", 1)[0]:
            a = a.split("=", 1)[0] + "=glob(*)"
        out.append(a)
    return out
