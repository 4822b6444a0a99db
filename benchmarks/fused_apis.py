"""Does the fused RNN kernel need its semi-private torch ops? Times the GRAB training step both ways.

The fused kernel's GRU backward step (``wat.models.backbones.rnn_fused._gru_backward_step``) writes the
derivatives of ``tanh`` and ``sigmoid`` straight into its preallocated gate-gradient buffer with
``torch.ops.aten.tanh_backward.grad_input`` / ``sigmoid_backward.grad_input`` (one pass, no temporary).
This script swaps in the same step written with public ops only (``g * (1 - n * n)``, ``g * s * (1 - s)``)
and times a GRAB-shape float32 training step (``benchmarks/train_step.py``'s shape and batch) with each,
alternating, in one process; both compute the same gradients (checked).

Usage::

    python benchmarks/fused_apis.py [--reps 3] [--threads 2]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch
from train_step import SHAPES, build_model, synthetic_batch

from wat.models.backbones import rnn_fused


def public_backward_step(s, t: int, dh: torch.Tensor, h_prev: torch.Tensor, w_hh_nrz: torch.Tensor) -> torch.Tensor:
    """``rnn_fused._gru_backward_step`` with public torch ops only (same arguments, same result)."""
    z, n, g_in = s.z[t], s.n[t], s.g_in[t]
    dh_direct = dh * z
    torch.mul(dh - dh * z, 1 - n * n, out=g_in)  # d(gi_n) = dh (1 - z) (1 - n^2)
    torch.mul(g_in, s.gh_n[t], out=s.g_r[t])
    torch.mul(dh, h_prev - n, out=s.g_z[t])
    rz = s.rz[t]
    s.g_rz[t].mul_(rz * (1 - rz))  # through the sigmoids
    torch.mul(g_in, s.r[t], out=s.g_hn[t])
    return torch.addmm(dh_direct, s.g_h[t], w_hh_nrz)


def main() -> None:
    """CLI."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    shape = SHAPES["grab"]
    torch.manual_seed(0)
    model = build_model(shape, "fused").train()
    batch = synthetic_batch(shape, torch.Generator().manual_seed(0), torch.float32)
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    variants = {"aten_backward_out": rnn_fused._gru_backward_step, "public_ops": public_backward_step}

    def grads(step_fn) -> list[torch.Tensor]:
        rnn_fused._gru_backward_step = step_fn
        loss, _ = model.loss(batch, torch.Generator().manual_seed(0))
        return [g.clone() for g in torch.autograd.grad(loss, list(model.parameters()))]

    diff = max(float((x - y).abs().max()) for x, y in zip(*(grads(f) for f in variants.values()), strict=True))
    gen = torch.Generator().manual_seed(0)
    times: dict[str, list[float]] = {k: [] for k in variants}
    for rep in range(a.reps + 1):  # the first round is the warm-up
        for name, fn in variants.items():
            rnn_fused._gru_backward_step = fn
            t = time.perf_counter()
            loss, _ = model.loss(batch, gen)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if rep:
                times[name].append(time.perf_counter() - t)
    med = {k: statistics.median(v) for k, v in times.items()}
    print(json.dumps({"benchmark": "fused kernel, GRU backward step: aten *_backward out= vs public ops",
                      "shape": "grab", "threads": a.threads, "max_abs_gradient_difference": diff,
                      "median_s": med, "times_s": times,
                      "public_over_aten": med["public_ops"] / med["aten_backward_out"]}, indent=1))


if __name__ == "__main__":
    main()
