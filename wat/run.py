"""Entry point: ``python -m wat.run [overrides]`` (Hydra; configs in ``conf/``).

``run(cfg)`` does the work and returns a flat dict of numbers (the sweep objective); ``main`` is the
thin Hydra shim around it.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Any

import hydra
from omegaconf import DictConfig, OmegaConf

from wat.data.build import load_split
from wat.data.dataset import DataError
from wat.data.summary import summarize, table1_row

log = logging.getLogger("wat.run")


def absolute_paths(cfg: DictConfig) -> dict[str, str]:
    """``paths.*`` made absolute against the launch directory."""
    return {k: str(Path(v).expanduser().resolve()) for k, v in OmegaConf.to_container(cfg.paths, resolve=True).items()}


def run(cfg: DictConfig) -> dict[str, Any]:
    """Prepare the configured dataset and report its statistics."""
    paths = absolute_paths(cfg)
    ds = OmegaConf.to_container(cfg.dataset, resolve=True)
    train = load_split(ds, paths["data_dir"], "train", with_transitions=True)
    test = load_split(ds, paths["data_dir"], "test", with_transitions=True)
    s = ds["sampler"]
    stats = summarize(train, test, window_fraction=s["window_fraction"], window_min=s["window_min"], step=s["step"],
                      step_quantile=s["step_quantile"], max_t0=s["max_t0"], stop_window=ds["stop"]["window"],
                      stop_threshold=ds["stop"]["threshold"])
    log.info("dataset %s from %s", ds["name"], train.path.parent)
    log.info("| dataset | motion len. | train | test | transi. | action |")
    log.info(table1_row(ds["name"], stats))
    log.info("properties: %s", {k: v for k, v in stats.items() if k != "per_action_length"})
    return stats


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> Any:
    """Hydra shim: bad input ends with a one-line error and exit status 1."""
    try:
        return run(cfg)
    except DataError as exc:
        log.error("%s", exc)
        sys.exit(1)


if __name__ == "__main__":
    main()
