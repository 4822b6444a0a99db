"""Aggregation over evaluation seeds (``docs/official-code.md``, "Aggregation over seeds") and table formatting."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = ["ci95", "format_mean_std", "mean_std"]


def mean_std(values: Sequence[float] | np.ndarray, ddof: int = 0) -> tuple[float, float]:
    """Mean and standard deviation of per-seed metric values.

    The official "±" is ``np.std`` with ``ddof = 0`` over the evaluation seeds of one trained
    model (``docs/official-code.md``, "Aggregation over seeds"), hence the default; pass
    ``ddof = 1`` for the sample estimate.

    Args:
        values: ``(n,)`` one value per seed, ``n > ddof``.
        ddof: delta degrees of freedom of ``np.std`` (0 = official, 1 = sample estimate).

    Returns:
        ``(mean, std)`` as Python floats.
    """
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.size == 0 or v.size <= ddof:
        raise ValueError(f"need more than ddof = {ddof} values, got {v.size}")
    return float(v.mean()), float(v.std(ddof=ddof))


def ci95(values: Sequence[float] | np.ndarray) -> float:
    """Half-width of the normal-approximation 95 % interval of the mean: ``1.96 · s / sqrt(n)``.

    ``s`` is the sample standard deviation (``ddof = 1``); 0 for a single value. The tables report the
    paper's ± std (:func:`mean_std`); this stays as the public helper for users who report intervals.

    Args:
        values: ``(n,)`` values, ``n >= 1``.

    Returns:
        The half-width as a Python float.
    """
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.size == 0:
        raise ValueError("need at least one value")
    if v.size == 1:
        return 0.0
    return float(1.96 * v.std(ddof=1) / math.sqrt(v.size))


def format_mean_std(mean: float, std: float, decimals: int) -> str:
    r"""LaTeX cell ``"<mean> $\pm$ <std>"`` with ``decimals`` digits, e.g. ``"92.6 $\pm$ 0.6"``.

    Args:
        mean: value to print first.
        std: spread to print after ``$\pm$``.
        decimals: digits after the decimal point for both numbers.

    Returns:
        The formatted string.
    """
    return f"{mean:.{decimals}f} $\\pm$ {std:.{decimals}f}"
