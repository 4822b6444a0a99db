"""Sampler cost vs a full training step, per embedded preset (prints JSON).

For each dataset preset: median time to draw one batch with the weakly-supervised sampler, median
time of one WAT (RNN) training step (forward, loss, backward, Adam) on such batches, and the
sampler's share of the sum. Usage: ``python benchmarks/sampler.py [--reps N] [--presets a,b]``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from omegaconf import OmegaConf

from wat.config import register_resolvers
from wat.data.loading import load_split, make_sampler

CONF = str(Path(__file__).resolve().parents[1] / "conf")


def bench(preset: str, reps: int, data_dir: str) -> dict:
    """Sampler and training-step medians for one preset."""
    with initialize_config_dir(version_base="1.3", config_dir=CONF):
        cfg = compose("config", overrides=[f"dataset={preset}"])
    data_cfg = OmegaConf.to_container(cfg.dataset, resolve=True)
    train = load_split(data_cfg, data_dir, "train", with_transitions=False)
    sampler = make_sampler(train, data_cfg)
    torch.manual_seed(0)
    model = instantiate(cfg.method.model)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    rng = np.random.default_rng(0)
    gen = torch.Generator().manual_seed(0)
    bs = int(data_cfg["train"]["batch_size"])
    t_s, t_t, rows = [], [], []
    for i in range(reps + 1):
        t0 = time.perf_counter()
        batch = sampler.sample(bs, rng)
        t1 = time.perf_counter()
        loss, _ = model.loss(batch, gen)
        opt.zero_grad()
        loss.backward()
        opt.step()
        t2 = time.perf_counter()
        if i:  # first call is a warm-up
            t_s.append(t1 - t0)
            t_t.append(t2 - t1)
            rows.append(batch.size)
    s, t = float(np.median(t_s)), float(np.median(t_t))
    return {"preset": preset, "histories": bs, "rows_mean": float(np.mean(rows)), "horizon": sampler.horizon,
            "sampler_s": round(s, 5), "train_step_s": round(t, 4), "sampler_share": round(s / (s + t), 4)}


def main() -> None:
    """CLI."""
    p = argparse.ArgumentParser()
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--presets", default="synthetic,synthetic_grab,synthetic_ntu,synthetic_babel")
    a = p.parse_args()
    register_resolvers()
    torch.set_num_threads(2)
    with tempfile.TemporaryDirectory() as d:
        out = [bench(x, a.reps, d) for x in a.presets.split(",")]
    print(json.dumps({"benchmark": "sampler_share", "threads": 2, "results": out}, indent=1))


if __name__ == "__main__":
    main()
