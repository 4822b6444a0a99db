"""Time one WAT training step (forward + loss + backward + Adam) with the RNN backbone.

``--device cpu|cuda|cuda:N`` and ``--precision fp32|bf16|fp64`` (``trainer.precision``: bf16 = the forward
under bfloat16 autocast, float32 weights and losses) choose what is timed; the official-style baseline
always runs in float32 without autocast on the same device, so its ratio is "this precision vs the
official float32".

Two shapes:

* ``grab``: the official GRAB configuration (``grab_rnn.yml``): D 165, t_his 25, horizon 526, 128 rows,
  nz 128, nh_rnn 128, nh_mlp [300, 200], 4 actions, BN, float32; weights rec/smooth/last/kl = 100/100/100/1,
  DCT smoothness L 10 / M 5 (not squared), pooled reconstruction.
* ``small``: an "embedded default" shape: D 72, t_his 10, horizon 130, 64 rows, nz 64, 8 actions.

The batch is synthetic and fixed (reused for every step): per row a smooth random walk (start
``N(0, 0.3^2)`` per dim, steps ``N(0, 0.01^2)``), a random real future length ``f`` (GRAB 75..476), odd rows
are pseudo-transitions with ``T0 ~ U{1..25}`` unsupervised filler frames, ``end_index = f - 1``, mask 1 on
``[T0, f + P)`` clipped to the horizon (``P = 50``), as the weakly-supervised sampler builds a
:class:`wat.types.MotionBatch`.

Protocol: ``torch.set_num_threads(threads)`` (default 2); 1 untimed warm-up step, then N timed steps
(``time.perf_counter``), median/min/max.  Before each timed step the script waits (up to
``--quiet-timeout`` s) until other processes use < 5 % of the CPUs over 1 s, and it measures the foreign
CPU share during the step (system busy time from ``/proc/stat`` minus this process's CPU time); a step
with >= 5 % foreign load is repeated (up to ``--max-tries`` attempts) and the headline median is over the
clean steps, as the official baseline's harness.  The matmul peak of the same run is ``torch.mm`` 2048^3
float32 into a preallocated output (median of 5, before and after).  FLOPs of one step (forward, loss and
backward; Adam is elementwise and not counted) come from ``torch.utils.flop_counter.FlopCounterMode``.

The official reference figure (3.391 s median per 128-row GRAB float32 step, official ``ActVAE`` + loss,
2 threads, 2-core machine) is quoted from ``docs/performance.md`` ("Official training step"); it is not
re-measured here.  ``--with-reference`` additionally times, alternating with the WAT step in the same
run and on the same weights, :class:`OfficialStyleStep` -- the official computation written as the
official code writes it (Python ``nn.GRUCell`` loops under autograd) -- which gives a same-machine,
same-conditions ratio.

Usage::

    python benchmarks/train_step.py [--device cpu] [--precision fp32] [--threads 2] [--grab-reps 3]
        [--small-reps 10] [--with-reference] [--with-reference-kernel] [--tune-malloc] [--out result.json]
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import platform
import resource
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import torch
from torch import Tensor, nn
from torch.utils.flop_counter import FlopCounterMode

from wat import losses
from wat.models.backbones import RNNBackbone
from wat.models.cvae import WAT
from wat.precision import Precision, precision
from wat.types import MotionBatch

OFFICIAL_GRAB_F32_MEDIAN_S = 3.391
"""Official ActVAE GRAB 128-row float32 training step median (docs/performance.md, not re-measured)."""
OFFICIAL_GRAB_F32_GFLOP = 197.2
"""Counted FLOPs of the official GRAB 128-row step (docs/performance.md, "Official training step")."""
TARGET_VS_OFFICIAL = {("cpu", "fp32"): 4.0, ("cpu", "bf16"): 8.0, ("cuda", "fp32"): 10.0, ("cuda", "bf16"): 10.0}
"""Speed-up over the official float32 computation (timed in the same run) that each (device, precision) aims at."""

SHAPES: dict[str, dict] = {
    "grab": dict(
        n_features=165, t_his=25, horizon=526, rows=128, nz=128, nh_rnn=128, nh_mlp=[300, 200], n_action=4,
        f_min=75, padding=50, max_t0=25,
    ),
    "small": dict(
        n_features=72, t_his=10, horizon=130, rows=64, nz=64, nh_rnn=128, nh_mlp=[300, 200], n_action=8,
        f_min=20, padding=50, max_t0=25,
    ),
}  # fmt: skip


def synthetic_batch(shape: dict, generator: torch.Generator, dtype: torch.dtype) -> MotionBatch:
    """Fixed synthetic batch of random walks with pseudo-transition rows (see the module docstring)."""
    b, n, h, d = shape["rows"], shape["t_his"], shape["horizon"], shape["n_features"]
    p = shape["padding"]
    start = torch.randn(b, 1, d, generator=generator, dtype=torch.float64) * 0.3
    steps = torch.randn(b, n + h, d, generator=generator, dtype=torch.float64) * 0.01
    walk = (start + torch.cumsum(steps, dim=1)).to(dtype)  # (B, N + H, D)
    f = torch.randint(shape["f_min"], h - p + 1, (b,), generator=generator)  # real future length incl. T0
    t0 = torch.randint(1, shape["max_t0"] + 1, (b,), generator=generator)
    t0 = torch.where(torch.arange(b) % 2 == 1, torch.minimum(t0, f - 1), torch.zeros_like(t0))
    t = torch.arange(h).unsqueeze(0)  # (1, H)
    mask = ((t >= t0.unsqueeze(1)) & (t < (f + p).unsqueeze(1))).to(dtype)  # (B, H)
    return MotionBatch(
        history=walk[:, :n].contiguous(),
        future=walk[:, n:].contiguous(),
        mask=mask,
        end_index=f - 1,
        t0=t0,
        action=torch.randint(0, shape["n_action"], (b,), generator=generator),
        history_action=torch.randint(0, shape["n_action"], (b,), generator=generator),
    )


def build_model(shape: dict, kernel: str = "auto") -> WAT:
    backbone = RNNBackbone(
        n_features=shape["n_features"],
        n_action=shape["n_action"],
        nz=shape["nz"],
        nh_rnn=shape["nh_rnn"],
        nh_mlp=list(shape["nh_mlp"]),
        use_bn=True,
        kernel=kernel,
    )
    return WAT(
        backbone=backbone,
        weights={"rec": 100.0, "smooth": 100.0, "last": 100.0, "kl": 1.0},
        smooth_length=10,
        smooth_basis=5,
        smooth_squared=False,
        rec_reduction="pooled",
    )


class OfficialStyleStep:
    """The official ``ActVAE.forward`` computation + loss, for an in-run side-by-side baseline.

    Python loops over ``nn.GRUCell`` under autograd, time-major, as ``models/motion_pred.py`` /
    ``models/rnn.py``: ``x_rnn`` once, ``e_rnn`` over the whole padded future gathered at ``end_index``
    (``h_y[fn == 1]``), each encoder step's state appended as ``h.unsqueeze(0)`` and concatenated, the
    decoder loop with ``cat([h_x, h_a, z, y])`` per step through a step-mode wrapper that re-places its
    state on the input's device each call (the official ``RNN`` in ``step`` mode with ``batch_to``); same loss
    terms.  It shares the parameters of ``model`` (an RNN-backbone :class:`WAT`), so both compute the same
    function.  Timed in the same process on the same batch and weights as the official code itself, it
    runs 2-8 % faster than the official step (docs/performance.md, "The official step and its in-repo
    twin"), so its ratios are close to ratios against the official code.
    """

    def __init__(self, model: WAT) -> None:
        bb = model.backbone
        self.model, self.bb = model, bb

        def cell(gru: nn.GRU) -> nn.GRUCell:
            c = nn.GRUCell(gru.input_size, gru.hidden_size)
            c.weight_ih, c.weight_hh = gru.weight_ih_l0, gru.weight_hh_l0
            c.bias_ih, c.bias_hh = gru.bias_ih_l0, gru.bias_hh_l0
            return c

        self.x_cell, self.e_cell = cell(bb.x_rnn), cell(bb.e_rnn)

    @staticmethod
    def _loop(c: nn.GRUCell, x: Tensor) -> Tensor:
        h = x.new_zeros(x.shape[1], c.hidden_size)
        out = []
        for t in range(x.shape[0]):
            h = c(x[t], h)
            out.append(h.unsqueeze(0))
        return torch.cat(out, 0)  # (T, B, nh)

    class _StepRNN:
        """The official ``RNN`` in ``step`` mode: holds ``hx``, moves it to the input's device every call."""

        def __init__(self, cell: nn.GRUCell, hx: Tensor) -> None:
            self.cell, self.hx = cell, hx

        def __call__(self, x: Tensor) -> Tensor:
            self.hx = self.hx.to(x.device)
            self.hx = self.cell(x, self.hx)
            return self.hx

    def loss(self, batch: MotionBatch, generator: torch.Generator) -> Tensor:
        bb, m = self.bb, self.model
        x = batch.history.transpose(0, 1)  # (N, B, D) time-major as the official code
        y = batch.future.transpose(0, 1)  # (H, B, D)
        act = nn.functional.one_hot(batch.action, bb.n_action).to(x.dtype)
        h_x = self._loop(self.x_cell, x)[-1]
        h_y = self._loop(self.e_cell, y).transpose(0, 1)[torch.arange(x.shape[1]), batch.end_index]
        h_a = bb.act_embed(act)
        h = bb.e_mlp(torch.cat([h_x, h_y, h_a], dim=1))
        mu, logvar = bb.e_mu(h), bb.e_logvar(h)
        h = bb.p_mlp(torch.cat([h_x, h_a], dim=1))
        mu_p, logvar_p = bb.p_mu(h), bb.p_logvar(h)
        eps = torch.randn(mu.shape, generator=generator, dtype=mu.dtype, device=mu.device)
        z = mu + eps * torch.exp(0.5 * logvar)
        d_rnn = self._StepRNN(bb.d_rnn, bb.drnn_mlp(h_x))
        preds, y_p = [], x[-1]
        for _ in range(y.shape[0]):
            y_p = bb.d_out(bb.d_mlp(d_rnn(torch.cat([h_x, h_a, z, y_p], dim=1)))) + x[-1]
            preds.append(y_p)
        pred = torch.stack(preds).transpose(0, 1)  # (B, H, D)
        terms = {
            "rec": losses.reconstruction(pred, batch.future, batch.mask, m.rec_reduction),
            "smooth": losses.dct_smoothness(
                batch.history, pred, m.smooth_length, m.smooth_basis, m.smooth_squared
            ),
            "last": losses.last_frame_smoothness(batch.history, pred),
            "kl": losses.kl_gaussians(mu, logvar, mu_p, logvar_p).mean(),
        }
        return losses.weighted_sum(terms, m.weights)


# ------------------------------------------------------------------------------------- load accounting
def _busy_jiffies() -> tuple[int, int]:
    """(busy, total) jiffies over all CPUs from /proc/stat."""
    with open("/proc/stat") as fh:
        vals = [int(v) for v in fh.readline().split()[1:]]
    idle = vals[3] + (vals[4] if len(vals) > 4 else 0)
    return sum(vals[:8]) - idle, sum(vals[:8])


class LoadMeter:
    """Foreign CPU share (other processes) over an interval, in fractions of all CPUs."""

    def __init__(self) -> None:
        self.tick = os.sysconf("SC_CLK_TCK")
        self.ncpu = os.cpu_count() or 1

    def start(self) -> None:
        self._busy0, _ = _busy_jiffies()
        self._own0 = time.process_time()
        self._wall0 = time.perf_counter()

    def stop(self) -> float:
        busy1, _ = _busy_jiffies()
        own = time.process_time() - self._own0
        wall = time.perf_counter() - self._wall0
        foreign = (busy1 - self._busy0) / self.tick - own
        return max(0.0, foreign / (wall * self.ncpu))

    def wait_quiet(self, threshold: float, timeout: float) -> float:
        """Sleep-poll 1 s windows until the foreign share is below ``threshold`` or ``timeout`` passes."""
        deadline = time.perf_counter() + timeout
        share = 1.0
        while True:
            self.start()
            time.sleep(1.0)
            share = self.stop()
            if share < threshold or time.perf_counter() > deadline:
                return share


# ---------------------------------------------------------------------------------------------- timing
def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def matmul_peak(reps: int, dtype: torch.dtype = torch.float32, device: torch.device | str = "cpu") -> dict:
    """Median GFLOP/s of a 2048^3 ``torch.mm`` into a preallocated output (the step's GEMM dtype)."""
    n = 2048
    device = torch.device(device)
    g = torch.Generator().manual_seed(0)
    a = torch.randn(n, n, generator=g).to(device=device, dtype=dtype)
    b = torch.randn(n, n, generator=g).to(device=device, dtype=dtype)
    c = torch.empty(n, n, device=device, dtype=dtype)
    torch.mm(a, b, out=c)
    times = []
    for _ in range(reps):
        _sync(device)
        t = time.perf_counter()
        torch.mm(a, b, out=c)
        _sync(device)
        times.append(time.perf_counter() - t)
    med = statistics.median(times)
    return {
        "shape": "2048x2048 @ 2048x2048",
        "dtype": str(dtype).removeprefix("torch."),
        "device": str(device),
        "median_s": med,
        "gflops": 2 * n**3 / med / 1e9,
    }


def count_flops(model: WAT, batch: MotionBatch, prec: Precision, device: torch.device) -> float:
    gen = torch.Generator(device=device).manual_seed(1)
    with FlopCounterMode(display=False) as counter:
        with prec.autocast(device):
            loss, _ = model.loss(batch, gen)
        loss.backward()
    model.zero_grad(set_to_none=True)
    return float(counter.get_total_flops())


def time_steps(
    steps: dict[str, Callable[[], None]],
    reps: int,
    meter: LoadMeter,
    quiet_timeout: float,
    max_foreign: float,
    max_tries: int,
) -> dict[str, dict]:
    """Time each named step until ``reps`` clean repetitions, alternating between the steps (A, B, A, ...).

    A repetition is clean when other processes used < ``max_foreign`` of the CPUs during it; an unclean
    one is repeated, up to ``max_tries`` attempts per repetition.  The headline median is over the clean
    repetitions (over all attempts if none was clean).
    """
    for step in steps.values():
        step()  # warm-up
    record: dict[str, dict[str, list]] = {k: {"times": [], "foreign": [], "faults": []} for k in steps}
    for _ in range(reps):
        for name, step in steps.items():
            for _attempt in range(max_tries):
                if quiet_timeout > 0:
                    meter.wait_quiet(max_foreign, quiet_timeout)
                meter.start()
                flt = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
                t = time.perf_counter()
                step()
                record[name]["times"].append(time.perf_counter() - t)
                record[name]["faults"].append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - flt)
                record[name]["foreign"].append(meter.stop())
                if record[name]["foreign"][-1] < max_foreign:
                    break
    out = {}
    for name, r in record.items():
        times, foreign = r["times"], r["foreign"]
        clean = [t for t, f in zip(times, foreign, strict=True) if f < max_foreign]
        use = clean or times
        out[name] = {
            "reps_requested": reps,
            "clean_reps": len(clean),
            "median_s": statistics.median(use),
            "min_s": min(use),
            "max_s": max(use),
            "clean_times_s": clean,
            "all_attempts_s": times,
            "foreign_cpu_share": foreign,
            "minor_page_faults": r["faults"],
        }
    return out


def bench_shape(
    name: str,
    reps: int,
    meter: LoadMeter,
    quiet_timeout: float,
    max_foreign: float,
    max_tries: int,
    with_reference: bool,
    with_reference_kernel: bool,
    device: torch.device,
    prec: Precision,
) -> dict:
    shape = SHAPES[name]
    torch.manual_seed(0)  # weights only; the benchmark's own noise uses explicit generators
    model = build_model(shape).train().to(device=device, dtype=prec.dtype)
    batch = synthetic_batch(shape, torch.Generator().manual_seed(0), prec.dtype).to(device=device)
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    gen = torch.Generator(device=device).manual_seed(0)

    def step() -> None:
        with prec.autocast(device):
            loss, _ = model.loss(batch, gen)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        _sync(device)

    steps = {"wat": step}
    if with_reference_kernel:  # the same model and weights through the readable kernel (nn.GRU / nn.GRUCell)

        def reference_kernel_step() -> None:
            model.backbone.kernel = "reference"
            try:
                step()
            finally:
                model.backbone.kernel = "auto"

        steps["reference_kernel"] = reference_kernel_step
    if with_reference:
        official = OfficialStyleStep(model)

        def official_step() -> None:  # float32 (the weights' dtype), no autocast: the official computation
            loss = official.loss(batch, gen)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            _sync(device)

        steps["official_style"] = official_step
    flops = count_flops(model, batch, prec, device)
    timed = time_steps(steps, reps, meter, quiet_timeout, max_foreign, max_tries)
    res = timed["wat"]
    res.update(
        shape={k: v for k, v in shape.items()},
        params=sum(p.numel() for p in model.parameters()),
        precision=prec.name,
        device=str(device),
        kernel="fused" if model.backbone.fused else "reference",
        gflop_per_step=flops / 1e9,
        gflops_achieved=flops / 1e9 / res["median_s"],
        rows_per_s=shape["rows"] / res["median_s"],
    )
    if with_reference_kernel:
        rk = timed["reference_kernel"]
        rk["what"] = "the same model through backbone.kernel=reference (plain nn.GRU encoders, nn.GRUCell loop)"
        rk["speedup_median"] = rk["median_s"] / res["median_s"]
        res["reference_kernel_same_run"] = rk
    if with_reference:
        ref = timed["official_style"]
        ref["what"] = (
            "official ActVAE computation re-implemented as Python nn.GRUCell loops (see OfficialStyleStep)"
        )
        ref["speedup_median"] = ref["median_s"] / res["median_s"]
        res["official_style_same_run"] = ref
    return res


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    parser.add_argument("--precision", default="fp32", choices=["fp32", "bf16", "fp64"])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--grab-reps", type=int, default=3)
    parser.add_argument("--small-reps", type=int, default=10)
    parser.add_argument("--shapes", nargs="+", default=["grab", "small"], choices=sorted(SHAPES))
    parser.add_argument(
        "--quiet-timeout", type=float, default=60.0, help="max s to wait for low foreign load"
    )
    parser.add_argument(
        "--max-foreign", type=float, default=0.05, help="max foreign CPU share of a clean rep"
    )
    parser.add_argument("--max-tries", type=int, default=4, help="attempts per repetition to get a clean one")
    parser.add_argument(
        "--tune-malloc",
        action="store_true",
        help="glibc only: mallopt(M_MMAP_MAX=0, M_TRIM_THRESHOLD=1 GiB) so freed memory stays mapped",
    )
    parser.add_argument(
        "--with-reference",
        action="store_true",
        help="also time an official-style (nn.GRUCell loop) step on the same weights, alternating A/B",
    )
    parser.add_argument("--with-reference-kernel", action="store_true",
                        help="also time backbone.kernel=reference on the same model, alternating in the same run")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    if args.tune_malloc:
        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_mmap_max = -1, -4
        if not (libc.mallopt(m_mmap_max, 0) and libc.mallopt(m_trim_threshold, 1 << 30)):
            raise RuntimeError("mallopt failed")
    torch.set_num_threads(args.threads)
    meter = LoadMeter()
    result: dict = {
        "benchmark": "wat.train_step (forward + loss + backward + Adam), RNN backbone",
        "machine": {
            "cpus": os.cpu_count(),
            "processor": platform.processor() or platform.machine(),
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
            "interop_threads": torch.get_num_interop_threads(),
            "malloc_tuned": args.tune_malloc,
        },
    }
    device, prec = torch.device(args.device), precision(args.precision)
    gemm_dtype = prec.compute or prec.dtype  # the dtype the step's matrix products run in
    result["machine"]["device"] = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
    result["matmul_peak"] = matmul_peak(5, gemm_dtype, device)
    if gemm_dtype != torch.float32:
        result["matmul_peak_float32"] = matmul_peak(5, torch.float32, device)
    peak = result["matmul_peak"]["gflops"]
    reps = {"grab": args.grab_reps, "small": args.small_reps}
    for name in args.shapes:
        res = bench_shape(
            name, reps[name], meter, args.quiet_timeout, args.max_foreign, args.max_tries, args.with_reference,
            args.with_reference_kernel, device, prec,
        )
        res["fraction_of_matmul_peak"] = res["gflops_achieved"] / peak
        result[name] = res
    result["peak_after"] = matmul_peak(5, gemm_dtype, device)
    if "grab" in result:
        med = result["grab"]["median_s"]
        result["vs_official"] = {
            "official_median_s": OFFICIAL_GRAB_F32_MEDIAN_S,
            "official_source": "docs/performance.md, 'Official training step' (GRAB, 128 rows, f32, 2 threads, torch "
            "2.15, another sitting): quoted, not re-measured; compare with official_style_same_run instead",
            "official_gflop_per_step": OFFICIAL_GRAB_F32_GFLOP,
            "speedup": OFFICIAL_GRAB_F32_MEDIAN_S / med,
        }
    target = TARGET_VS_OFFICIAL.get((device.type, prec.name))
    for name in args.shapes:
        same_run = result[name].get("official_style_same_run")
        if same_run is not None and target is not None:
            result[name]["target"] = {"vs": "official_style_same_run (float32)", "min_speedup": target,
                                      "speedup": same_run["speedup_median"],
                                      "met": same_run["speedup_median"] >= target}
    text = json.dumps(result, indent=2)
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
