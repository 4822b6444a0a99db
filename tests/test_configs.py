"""Every option of every config group composes, resolves and instantiates (catches misspelled keys)."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import CONF_DIR, compose_cfg
from hydra.utils import instantiate
from omegaconf import OmegaConf

from wat.config import config_hash, expand_all, register_resolvers
from wat.data.synthetic import SyntheticSpec
from wat.models.predictor import Predictor
from wat.train import Trainer

register_resolvers()


def options(group: str) -> list[str]:
    return sorted(p.stem for p in (Path(CONF_DIR) / group).glob("*.yaml"))


@pytest.mark.parametrize("dataset", options("dataset"))
@pytest.mark.parametrize("backbone", options("backbone"))
def test_dataset_backbone_instantiate(dataset: str, backbone: str) -> None:
    cfg = compose_cfg([f"dataset={dataset}", f"backbone={backbone}"])
    resolved = OmegaConf.to_container(cfg, resolve=True)
    ds = resolved["dataset"]
    assert ds["n_features"] == (len(ds["feature_index"]) if ds["feature_index"] else ds["stored_dim"])
    assert set(ds["weights"][backbone]) == {"rec", "smooth", "last", "kl"}
    model = instantiate(cfg.method.model)
    assert isinstance(model, Predictor)
    Trainer(**resolved["trainer"])
    if ds["synthetic"] is not None:
        from wat.data.loading import synthetic_spec

        assert isinstance(synthetic_spec(ds), SyntheticSpec)
    else:
        assert "{split}" in ds["file"]


@pytest.mark.parametrize("group", ["ablation", "trainer", "eval", "tracking"])
def test_every_option_composes(group: str) -> None:
    for opt in options(group):
        cfg = compose_cfg([f"{group}={opt}"])
        OmegaConf.to_container(cfg, resolve=True)
        Trainer(**OmegaConf.to_container(cfg.trainer, resolve=True))


def test_ablations_change_only_declared_fields() -> None:
    base = OmegaConf.to_container(compose_cfg([]), resolve=True)
    expect = {
        "no_padding": {("dataset", "sampler", "padding"): 0},
        "no_weakly_sup": {("dataset", "sampler", "weakly_sup"): False},
        "gt_transi": {("dataset", "sampler", "weakly_sup"): False, ("dataset", "sampler", "gt_transi"): True},
        "gt_transi_weakly_sup": {("dataset", "sampler", "weakly_sup"): True, ("dataset", "sampler", "gt_transi"): True},
        "both": {},
    }
    assert set(expect) == set(options("ablation"))
    for name, changes in expect.items():
        cfg = OmegaConf.to_container(compose_cfg([f"ablation={name}"]), resolve=True)
        assert cfg["ablation"]["name"] == name
        for path, value in changes.items():
            node = cfg
            for p in path:
                node = node[p]
            assert node == value
        cfg["ablation"] = base["ablation"]
        for path in changes:
            node, ref = cfg, base
            for p in path[:-1]:
                node, ref = node[p], ref[p]
            node[path[-1]] = ref[path[-1]]
        assert config_hash(cfg) == config_hash(base)  # nothing else changed


def test_launcher_configs_compose() -> None:
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(version_base="1.3", config_dir=CONF_DIR):
        for opt in ("slurm", "slurm_local", "joblib"):
            c = compose("config", overrides=[f"hydra/launcher={opt}"], return_hydra_config=True)
            assert "_target_" in c.hydra.launcher


def test_expand_all_and_hash() -> None:
    assert expand_all(["x", "-m", "ablation=all", "seed=0,1", "dataset.name=all"]) == [
        "x", "-m", "ablation=glob(*)", "seed=0,1", "dataset.name=all"]
    a = OmegaConf.to_container(compose_cfg([]), resolve=True)
    b = OmegaConf.to_container(compose_cfg(["tracking=none", "trainer.progress=false", "paths.output_dir=/x"]),
                               resolve=True)
    c = OmegaConf.to_container(compose_cfg(["seed=1"]), resolve=True)
    assert config_hash(a) == config_hash(b) != config_hash(c)
