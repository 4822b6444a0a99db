"""The WAT conditional VAE (paper Sec. 3.1-3.4, eq. 1-7) composed with an RNN or Transformer backbone.

The backbone provides the three networks of the CVAE (the backbone contract; batch-first tensors):

* ``posterior(history, future, end_index, mask, action) -> (mu, logvar)``: ``q_phi(z | X, Y, a)``;
* ``prior(history, action) -> (mu, logvar)``: the learned prior ``p_psi(z | X, a)``;
* ``decode(history, action, z, horizon) -> (B, H, D)``: ``p_theta(Y | z, X, a)``, the predicted future
  ``yhat_1 .. yhat_H``.

with ``history`` ``(B, N, D)`` observed poses, ``future`` ``(B, H, D)`` padded target future, ``end_index``
``(B,)`` int64 index of each row's last real future frame, ``mask`` ``(B, H)`` 1 where a future frame is
supervised (0 on the ``T0`` transition filler and after ``T + P``), ``action`` ``(B,)`` int64 labels,
``z`` ``(B, nz)``, and ``mu``, ``logvar`` each ``(B, nz)``.  Each backbone's docstrings say only how it
computes these.

Training (official ``exp_vae_act.py``): ``z = mu + eps * exp(logvar / 2)`` from the posterior, decoded to
the full padded horizon, with the loss of ``wat.losses`` (``docs/official-code.md``, "Losses")::

    L = w_rec L_rec + w_smooth L_dct + w_last L_last + w_kl mean_b KL(q || p)

Sampling draws ``z`` from the learned prior (``mu_p + eps * sigma_p``).  All noise comes from the
``torch.Generator`` passed in; dropout layers of a backbone (the Transformer's) use torch's global RNG,
as ``nn.Dropout`` takes no generator.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor, nn

from wat import losses
from wat.models.predictor import Predictor
from wat.types import MotionBatch

LOSS_TERMS: tuple[str, ...] = ("rec", "smooth", "last", "kl")
"""Names of the WAT loss terms, i.e. the required keys of the ``weights`` mapping."""


def _gaussian_noise(like: Tensor, generator: torch.Generator | None) -> Tensor:
    """Standard normal noise shaped like ``like`` drawn from ``generator``."""
    return torch.randn(like.shape, generator=generator, dtype=like.dtype, device=like.device)


class WAT(Predictor):
    """Weakly-supervised action-transition CVAE with a learned action- and history-conditioned prior."""

    def __init__(
        self,
        *,
        backbone: nn.Module,
        weights: Mapping[str, float],
        smooth_length: int,
        smooth_basis: int,
        smooth_squared: bool,
        rec_reduction: str,
    ) -> None:
        """Build the model.

        Args:
            backbone: an ``RNNBackbone`` or ``TransformerBackbone`` (anything with ``posterior``,
                ``prior`` and ``decode`` of the same signatures).
            weights: loss weights, keys exactly ``rec``, ``smooth``, ``last``, ``kl`` (official GRAB
                ``{rec: 100, smooth: 100, last: 100, kl: 1}``).
            smooth_length: ``L`` frames on each side of the history/prediction junction (official 10).
            smooth_basis: ``M`` low-frequency DCT bases (official 5).
            smooth_squared: square the DCT residual norm (paper eq. 4) or not (official code).
            rec_reduction: ``"pooled"`` (official GRAB/NTU/HumanAct12) or ``"per_sequence"`` (BABEL).

        Raises:
            ValueError: on wrong weight keys or an unknown ``rec_reduction``.
        """
        super().__init__()
        weights = losses.check_weights("WAT", weights, LOSS_TERMS)
        losses.check_reduction(rec_reduction)
        self.backbone = backbone
        self.weights = weights
        self.smooth_length = smooth_length
        self.smooth_basis = smooth_basis
        self.smooth_squared = smooth_squared
        self.rec_reduction = rec_reduction

    def loss(self, batch: MotionBatch, generator: torch.Generator | None) -> tuple[Tensor, dict[str, Tensor]]:
        """WAT training loss on one batch.

        Args:
            batch: training batch (batch-first, see :class:`wat.types.MotionBatch`).
            generator: source of the reparameterisation noise.

        Returns:
            ``(total, terms)``: the weighted scalar loss and the detached unweighted terms
            ``rec``, ``smooth``, ``last``, ``kl``.
        """
        mu, logvar = self.backbone.posterior(
            batch.history, batch.future, batch.end_index, batch.mask, batch.action
        )
        z = mu + _gaussian_noise(mu, generator) * torch.exp(0.5 * logvar)  # (B, nz)
        pred = self.backbone.decode(
            batch.history, batch.action, z, horizon=batch.future.shape[1]
        )  # (B, H, D)
        mu_p, logvar_p = self.backbone.prior(batch.history, batch.action)
        terms = self._terms(batch, pred, mu, logvar, mu_p, logvar_p)
        total = losses.weighted_sum(terms, self.weights)
        return total, {k: v.detach() for k, v in terms.items()}

    def _terms(
        self, batch: MotionBatch, pred: Tensor, mu: Tensor, logvar: Tensor, mu_p: Tensor, logvar_p: Tensor
    ) -> dict[str, Tensor]:
        return {
            "rec": losses.reconstruction(pred, batch.future, batch.mask, self.rec_reduction),
            "smooth": losses.dct_smoothness(
                batch.history, pred, self.smooth_length, self.smooth_basis, self.smooth_squared
            ),
            "last": losses.last_frame_smoothness(batch.history, pred),
            "kl": losses.kl_gaussians(mu, logvar, mu_p, logvar_p).mean(),
        }

    def reconstruct(self, batch: MotionBatch) -> tuple[Tensor, dict[str, Tensor]]:
        """Deterministic reconstruction: decode the posterior mean (the official eval-mode ``forward``).

        Training and evaluation do not call it; it stays as the user-facing way to reconstruct a batch
        (e.g. for figures); a test checks its terms against an independent computation at ``z`` = the
        posterior mean.

        Args:
            batch: a batch.

        Returns:
            ``(pred, terms)``: ``(B, H, D)`` reconstruction and the unweighted loss terms (detached).
        """
        mu, logvar = self.backbone.posterior(
            batch.history, batch.future, batch.end_index, batch.mask, batch.action
        )
        pred = self.backbone.decode(batch.history, batch.action, mu, horizon=batch.future.shape[1])
        mu_p, logvar_p = self.backbone.prior(batch.history, batch.action)
        terms = self._terms(batch, pred, mu, logvar, mu_p, logvar_p)
        return pred, {k: v.detach() for k, v in terms.items()}

    def prior(self, history: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        """The learned prior ``p(z | X, a)``: its mean and log-variance, each ``(B, nz)``.

        Args:
            history: ``(B, N, D)`` observed poses.
            action: ``(B,)`` int64 labels.
        """
        return self.backbone.prior(history, action)

    def decode(self, history: Tensor, action: Tensor, z: Tensor, horizon: int) -> Tensor:
        """Decode given latent codes: the future of ``history`` performing ``action`` for code ``z``.

        What :meth:`sample` does after drawing ``z`` from the prior; call it with codes of your own, e.g.
        an interpolation between two codes, or the same fixed codes for every model of a figure.

        Args:
            history: ``(B, N, D)`` observed poses.
            action: ``(B,)`` int64 labels.
            z: ``(B, nz)`` latent codes.
            horizon: frames ``H`` to generate.

        Returns:
            ``(B, H, D)``.
        """
        return self.backbone.decode(history, action, z, horizon=horizon)

    def sample(
        self, history: Tensor, action: Tensor, k: int, horizon: int, generator: torch.Generator | None
    ) -> Tensor:
        """Draw ``k`` futures per row with ``z`` from the learned prior (:meth:`prior`, then :meth:`decode`).

        Args:
            history: ``(B, N, D)`` observed poses.
            action: ``(B,)`` int64 labels.
            k: samples per row.
            horizon: frames ``H`` to generate.
            generator: source of the latent noise.

        Returns:
            ``(B, K, H, D)``; ``[:, j]`` is the ``j``-th sample of each row.
        """
        b, _, d = history.shape
        mu_p, logvar_p = self.prior(history, action)  # (B, nz) each
        mu_p = mu_p.repeat_interleave(k, dim=0)  # (B*K, nz), row b's K copies contiguous
        logvar_p = logvar_p.repeat_interleave(k, dim=0)  # (B*K, nz)
        z = mu_p + _gaussian_noise(mu_p, generator) * torch.exp(0.5 * logvar_p)  # (B*K, nz)
        hist = history.repeat_interleave(k, dim=0)  # (B*K, N, D)
        act = action.repeat_interleave(k, dim=0)  # (B*K,)
        pred = self.decode(hist, act, z, horizon)  # (B*K, H, D)
        return pred.reshape(b, k, horizon, d)  # (B, K, H, D)

    def sample_posterior(self, batch: MotionBatch, k: int, generator: torch.Generator | None) -> Tensor:
        """:meth:`wat.models.predictor.Predictor.sample_posterior`: ``z ~ q(z | X, Y, a)``, then :meth:`decode`."""
        mu, logvar = self.backbone.posterior(batch.history, batch.future, batch.end_index, batch.mask,
                                             batch.action)  # (B, nz) each
        b, _, d = batch.history.shape
        mu, logvar = mu.repeat_interleave(k, dim=0), logvar.repeat_interleave(k, dim=0)  # (B*K, nz)
        z = mu + _gaussian_noise(mu, generator) * torch.exp(0.5 * logvar)
        pred = self.decode(batch.history.repeat_interleave(k, dim=0), batch.action.repeat_interleave(k, dim=0), z,
                           batch.future.shape[1])
        return pred.reshape(b, k, -1, d)  # (B, K, H, D)
