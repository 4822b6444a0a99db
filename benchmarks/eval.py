"""One GRAB-shaped evaluation batch: sampling + stop + classifier + Div + Div_w, exact DTW vs fastdtw (prints JSON).

``--device cpu|cuda|cuda:N`` runs the model, the stop criterion, the classifier and the metrics there (DTW:
the numba recursion on the CPU, the torch wavefront elsewhere; the script checks that both give the same
Div_w on this batch). ``--precision bf16`` samples under bfloat16 autocast, which the evaluation itself does
not do (it samples in float32: bf16 noise moves the stop criterion); the option measures what it would
save (the metrics stay float32).

Shape as the official ``run.sh`` evaluation (``--nk 10 --bs 5``): 5 histories x 4 actions x 10 samples
= 200 rows, t_his 25, horizon 526, D 165, WAT RNN of the GRAB size (nz 128, GRU 128, MLP [300, 200]),
untrained weights (the cost does not depend on them, except through the stop frames; to make the
stop lengths realistic the samples are stopped by the official criterion on the generated motion and,
for the DTW part, also on random-walk motions that freeze at U[75, 526], the "rand" scenario of
docs/performance.md, "Official DTW diversity").

Parts timed (median over ``--reps`` after a warm-up): ``sample`` (prior sampling of 200 rows),
``stop`` (variance stop on 200 x 551 frames), ``classifier`` (an untrained GRAB-size evaluation classifier,
GRU 128 + MLP [300, 200], reading the 200 motions at their stop frames), ``div`` (per-frame Div over the
first 476 frames), ``div_w_exact`` (exact DTW Div_w over 20 x 45 pairs),
``div_w_fastdtw`` (fastdtw radius 1 with a Euclidean frame cost on a subset of pairs, scaled to 900).
The official CPU path for the same batch is 23.6 s in float64 (docs/performance.md, "Official evaluation
batch": sampling 1.214 + stop 0.526 + classifier 0.504 + Div 0.052 + Div_w 21.29 s); it is quoted, not
re-measured.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
import torch

from wat.metrics import diversity, diversity_dtw, stop_frames, stop_lengths
from wat.metrics.dtw import dtw_fastdtw
from wat.models.backbones import RNNBackbone
from wat.models.classifier import ActionClassifier, classify
from wat.models.cvae import WAT
from wat.precision import precision

OFFICIAL_BATCH_F64_S = 23.6
OFFICIAL_DIV_W_F64_S = 21.29


def _timeit(fn, reps: int, device: torch.device) -> tuple[float, object]:
    def sync() -> None:
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    out = fn()  # warm-up
    times = []
    for _ in range(reps):
        sync()
        t = time.perf_counter()
        out = fn()
        sync()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def frozen_walks(rng: np.random.Generator, rows: int, t_his: int, horizon: int,
                 dim: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Random walks that freeze at a random future length U[75, 526] (the official DTW figures' 'rand')."""
    steps = rng.normal(0, 0.01, size=(rows, t_his + horizon, dim))
    lens = rng.integers(75, horizon + 1, size=rows)
    for i, n in enumerate(lens):
        steps[i, t_his + n :] = 0.0
    x = rng.normal(0, 0.3, size=(rows, 1, dim)) + np.cumsum(steps, axis=1)
    return torch.from_numpy(x).float(), torch.from_numpy(lens)


def main() -> None:
    """CLI."""
    p = argparse.ArgumentParser()
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--fastdtw-pairs", type=int, default=45)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    p.add_argument("--precision", default="fp32", choices=["fp32", "bf16"])
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    dev, prec = torch.device(a.device), precision(a.precision)
    n_hist, n_act, k, t_his, horizon, dim = 5, 4, 10, 25, 526, 165
    torch.manual_seed(0)
    model = WAT(backbone=RNNBackbone(n_features=dim, n_action=n_act, nz=128, nh_rnn=128, nh_mlp=[300, 200],
                                     use_bn=True, kernel="fused"),
                weights={"rec": 100.0, "smooth": 100.0, "last": 100.0, "kl": 1.0}, smooth_length=10, smooth_basis=5,
                smooth_squared=True, rec_reduction="pooled").eval().to(dev)
    classifier = ActionClassifier(n_features=dim, n_action=n_act, nh_rnn=128, nh_mlp=[300, 200], use_bn=False,
                                  dropout=0.0).eval().to(dev)
    rng = np.random.default_rng(0)
    hist = torch.from_numpy(rng.normal(0, 0.3, size=(n_hist, t_his, dim))).float().to(dev)
    xr = hist.repeat_interleave(n_act, 0)  # (20, t_his, D)
    labels = torch.arange(n_act, device=dev).repeat(n_hist)
    gen = torch.Generator(device=dev).manual_seed(0)

    def sample() -> torch.Tensor:
        with torch.no_grad(), prec.autocast(dev):
            return model.sample(xr, labels, k, horizon, gen).float()  # (20, 10, 526, 165)

    t_sample, y = _timeit(sample, a.reps, dev)
    full = torch.cat([xr[:, None].expand(-1, k, -1, -1), y], 2).flatten(0, 1)  # (200, 551, 165)
    t_stop, stop = _timeit(lambda: stop_frames(full, 5, 0.015, 100), a.reps, dev)
    with torch.no_grad():
        t_cls, _ = _timeit(lambda: classify(classifier, full, stop, 512), a.reps, dev)
    t_div, _ = _timeit(lambda: diversity(y[:, :, : 501 - t_his]), a.reps, dev)
    walks, true_len = frozen_walks(rng, n_hist * n_act * k, t_his, horizon, dim)
    walks, true_len = walks.to(dev), true_len.to(dev)
    stop_w = stop_frames(walks, 5, 0.015, 100)
    lens = stop_lengths(stop_w, t_his).view(n_hist * n_act, k)
    fut = walks[:, t_his:].reshape(n_hist * n_act, k, horizon, dim)
    t_dtw, div_w = _timeit(lambda: diversity_dtw(fut, lens), a.reps, dev)
    other = diversity_dtw(fut.cpu(), lens.cpu()) if dev.type != "cpu" else None  # numba on the CPU
    fut, lens = fut.cpu(), lens.cpu()
    # fastdtw on the first pairs of the same batch, scaled to all 900
    pairs = [(g, i, j) for g in range(n_hist * n_act) for i in range(k) for j in range(i + 1, k)][: a.fastdtw_pairs]
    ga = torch.stack([fut[g, i] for g, i, _ in pairs])
    gb = torch.stack([fut[g, j] for g, _, j in pairs])
    la = torch.tensor([int(lens[g, i]) for g, i, _ in pairs])
    lb = torch.tensor([int(lens[g, j]) for g, _, j in pairs])
    t0 = time.perf_counter()
    f_cost, f_len = dtw_fastdtw(ga, gb, la, lb, radius=1)
    t_fast = (time.perf_counter() - t0) * 900 / len(pairs)
    from wat.metrics import dtw

    e_cost, e_len = dtw(ga, gb, la, lb)
    rel = ((f_cost / f_len) - (e_cost / e_len)).abs() / (e_cost / e_len)
    total = t_sample + t_stop + t_cls + t_div + t_dtw
    print(json.dumps({
        "benchmark": "eval_batch_grab", "threads": a.threads, "device": str(dev), "precision": prec.name,
        "rows": int(full.shape[0]), "frames": int(full.shape[1]), "dim": dim, "dtype": "float32",
        "stop_detected_exactly": float((stop_w - t_his + 1 == true_len).float().mean()),
        "seconds": {"sample": round(t_sample, 3), "stop": round(t_stop, 3), "classifier": round(t_cls, 3),
                    "div": round(t_div, 3), "div_w_exact": round(t_dtw, 3),
                    "div_w_fastdtw_scaled": round(t_fast, 2), "batch_total": round(total, 3),
                    "sample_stop_div_w": round(t_sample + t_stop + t_dtw, 3)},
        "div_w": float(div_w.mean()),
        "div_w_cpu_numba_max_rel_diff": None if other is None else float(
            ((div_w.cpu() - other).abs() / other.abs().clamp_min(1e-12)).max()),
        "ratio_fastdtw_over_exact": round(t_fast / t_dtw, 1),
        "fastdtw_rel_err_cost_per_len_max": float(rel.max()),
        "official_batch_f64_s": OFFICIAL_BATCH_F64_S,
        "ratio_official_over_ours": round(OFFICIAL_BATCH_F64_S / total, 1),
        "official_div_w_f64_s": OFFICIAL_DIV_W_F64_S,
        "note": "official figures quoted from docs/performance.md (float64), not re-measured",
    }, indent=1))


if __name__ == "__main__":
    main()
