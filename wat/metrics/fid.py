"""Fréchet distance between feature distributions (paper Sec. 4.2, eq. 9).

Two conventions for the "covariance" ``Σ`` (``docs/official-code.md``, "Evaluation: FID"):

* ``centered=False`` — the official ("paper") mode: ``Σ = fᵀf / N``, the *non-centred* second
  moment ``E[f fᵀ]``.  The official evaluation builds the generated statistics this way and the
  shipped ground-truth statistics files store the same quantity, so the released FID numbers can
  only be matched with this mode on both sides.
* ``centered=True`` — the standard FID covariance ``(f − μ)ᵀ(f − μ) / (N − 1)`` (as ``numpy.cov``).
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.linalg
from torch import Tensor

__all__ = ["feature_statistics", "frechet_distance"]

ArrayLike = Tensor | np.ndarray


def _as_f64(x: ArrayLike) -> np.ndarray:
    if isinstance(x, Tensor):
        x = x.detach().cpu().double().numpy()
    return np.asarray(x, dtype=np.float64)


def feature_statistics(feats: ArrayLike, centered: bool) -> tuple[np.ndarray, np.ndarray]:
    """Mean and (second-moment or covariance) matrix of perception features for eq. 9.

    Computed in float64 whatever the input dtype.

    Args:
        feats: ``(N, F)`` features (torch tensor or numpy array).
        centered: ``False`` for the official non-centred ``Σ = fᵀf / N`` ("paper" mode, needed to
            compare with the official GT statistics); ``True`` for the standard covariance
            ``(f − μ)ᵀ(f − μ) / (N − 1)`` (requires ``N >= 2``).

    Returns:
        ``(mu, sigma)``: ``(F,)`` and ``(F, F)`` float64 numpy arrays.
    """
    f = _as_f64(feats)
    if f.ndim != 2 or f.shape[0] < 1:
        raise ValueError(f"feats must be (N, F) with N >= 1, got shape {f.shape}")
    n = f.shape[0]
    mu = f.mean(axis=0)
    if centered:
        if n < 2:
            raise ValueError("the centred covariance needs N >= 2 features")
        fc = f - mu
        sigma = fc.T @ fc / (n - 1)
    else:
        sigma = f.T @ f / n
    return mu, sigma


def _trace_sqrt_product(s1: np.ndarray, s2: np.ndarray, eps: float) -> float:
    with warnings.catch_warnings():  # the official sqrtm(..., disp=False): no "Matrix is singular" warning
        warnings.simplefilter("ignore", scipy.linalg.LinAlgWarning)
        covmean = scipy.linalg.sqrtm(s1 @ s2)
        if not np.isfinite(covmean).all():
            # Singular product: regularise both, as the official code does.
            off = np.eye(s1.shape[0]) * eps
            covmean = scipy.linalg.sqrtm((s1 + off) @ (s2 + off))
    return float(np.trace(np.real(covmean)))


def frechet_distance(
    mu1: ArrayLike, sigma1: ArrayLike, mu2: ArrayLike, sigma2: ArrayLike, eps: float = 1e-6
) -> float:
    """Fréchet distance ``||μ1 − μ2||² + tr(Σ1 + Σ2 − 2 (Σ1 Σ2)^{1/2})`` of eq. 9, in float64.

    ``(Σ1 Σ2)^{1/2}`` is ``scipy.linalg.sqrtm``; its imaginary part, numerical noise for PSD inputs,
    is dropped (the official code raises when the diagonal's imaginary part exceeds 1e-3,
    ``docs/official-code.md`` ("Evaluation: FID") — here the real part is always taken).  If the
    product is singular (rank-deficient statistics: inactive classifier features or fewer features than
    dimensions) and the root is not finite, it is recomputed with ``eps·I`` added to both matrices,
    the official ``utils/fid.py`` fallback; a finite root of a singular product is used as it is, as
    the official code does (that is how its published numbers were computed).  A negative
    result within rounding (``> −1e-6 ·`` the scale
    ``||μ1||² + ||μ2||² + tr Σ1 + tr Σ2``) is clamped to 0; a more negative one signals invalid
    (non-PSD) input and is returned unchanged.
    Symmetric in its two arguments up to rounding.  scipy's ``LinAlgWarning`` is silenced, as the
    official ``disp=False`` does; :mod:`wat.evaluate` says once per run when the statistics are
    rank-deficient.

    Args:
        mu1: ``(F,)`` mean of the first set (e.g. generated features).
        sigma1: ``(F, F)`` its matrix from :func:`feature_statistics` (same mode on both sides).
        mu2: ``(F,)`` mean of the second set (e.g. ground truth).
        sigma2: ``(F, F)`` its matrix.
        eps: diagonal offset used only when the plain square root is not finite.

    Returns:
        The distance as a Python float.
    """
    m1, m2 = np.atleast_1d(_as_f64(mu1)), np.atleast_1d(_as_f64(mu2))
    s1, s2 = np.atleast_2d(_as_f64(sigma1)), np.atleast_2d(_as_f64(sigma2))
    if m1.shape != m2.shape or s1.shape != s2.shape or s1.shape != (m1.shape[0], m1.shape[0]):
        raise ValueError(f"inconsistent shapes: mu {m1.shape}/{m2.shape}, sigma {s1.shape}/{s2.shape}")
    diff = m1 - m2
    tr_covmean = _trace_sqrt_product(s1, s2, eps)
    val = float(diff @ diff + np.trace(s1) + np.trace(s2) - 2.0 * tr_covmean)
    if val < 0.0:
        scale = float(m1 @ m1 + m2 @ m2 + np.trace(s1) + np.trace(s2))
        if val > -1e-6 * max(scale, 1e-300):
            val = 0.0
    return val
