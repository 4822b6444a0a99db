"""ACTOR (Petrovich et al., ICCV 2021) adapted to history-conditioned prediction (WAT paper Sec. 4.2).

WAT Sec. 4.2: "we modify the transformer decoder of ACTOR to condition it on the historical motion."  WAT
publishes no baseline code; this is ``docs/baselines.md`` ("ACTOR adaptation"), **option A**
(memory = ``[z + b_a ; history tokens]``, the closer reading of that one sentence):

* encoder (ACTOR's, unchanged): ``[mu_token[a], sigma_token[a], Linear(y_1..y_T)]`` + sinusoidal PE
  through a post-norm ``TransformerEncoder`` (GELU); the future frames the sampler masks out (``mask == 0``:
  the ``T0`` pseudo-transition filler and the tail after ``T + P``) are hidden keys; the outputs at the two
  token positions are ``mu`` and ``logvar`` of a **sequence-level** latent ``z`` in ``R^{d_model}``;
* prior ``N(0, I)`` (ACTOR's);
* history encoder (the adaptation): ``Linear(x_1..x_N)`` + PE through a small ``TransformerEncoder``;
* decoder: ACTOR's ``TransformerDecoder`` whose queries are the positional encodings of the ``H`` future
  frames; its memory is ACTOR's single token ``z + action_bias[a]`` followed by the ``N`` history tokens
  (the adaptation).  History and future share one timeline, so history position ``i`` gets PE ``i`` and
  future frame ``t`` gets PE ``N + t``;
* output ``Linear(d_model -> D)`` plus the residual ``x_N`` (as WAT's transformer drafts, avoids a jump);
* variable length: one forward pass decodes ``H = T_max`` frames; training uses WAT's padded futures with
  the loss masked to the ``T + P`` supervised frames; at test time WAT's variance stop rule applies (a
  sequence-level ``z`` gives smooth output);
* loss: ``rec`` = masked pose MSE averaged over the ``D`` pose dims (ACTOR's masked ``F.mse_loss``), i.e.
  ``wat.losses.reconstruction / D``; ``kl`` = ``KL(q || N(0, I))`` **summed** over rows and latent dims, as
  ACTOR does (``lambda_kl = 1e-5``).  No vertex loss (needs the SMPL model).

Dropout (encoder/decoder layers and positional encoding) uses torch's global RNG: ``nn.Dropout`` takes no
generator, as for WAT's transformer backbone.  Use ``eval()`` or ``dropout=0`` where bitwise reproducibility
from a ``torch.Generator`` alone is required.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor, nn

from wat import losses
from wat.models.backbones.transformer import LayerSizes, SinusoidalPositionalEncoding
from wat.models.predictor import Predictor
from wat.types import MotionBatch


class ACTOR(Predictor):
    """ACTOR's transformer CVAE with per-action distribution tokens, decoder conditioned on the history."""

    def __init__(
        self,
        *,
        n_features: int,
        n_action: int,
        d_model: int,
        n_head: int,
        n_layer: int,
        n_layer_history: int,
        d_ff: int,
        dropout: float,
        max_len: int,
        weights: Mapping[str, float],
        rec_reduction: str,
    ) -> None:
        """Build the transformer CVAE and its history encoder.

        Args:
            n_features: pose dimension ``D``.
            n_action: number of action labels.
            d_model: model width, also the latent size (ACTOR 256).
            n_head: attention heads (ACTOR 4).
            n_layer: layers of the encoder and of the decoder (ACTOR 8).
            n_layer_history: layers of the history encoder (the adaptation; 2-4 for small data).
            d_ff: feed-forward width (ACTOR 1024).
            dropout: dropout of every layer and of the positional encoding (ACTOR 0.1).
            max_len: longest sequence the positional encoding supports (``>= N + H`` and ``>= 2 + H``).
            weights: loss weights, keys ``rec`` and ``kl`` (ACTOR ``{rec: 1, kl: 1e-5}``).
            rec_reduction: ``pooled`` or ``per_sequence`` (see :func:`wat.losses.reconstruction`).

        Raises:
            ValueError: on wrong weight keys or an unknown reduction.
        """
        super().__init__()
        weights = losses.check_weights("ACTOR", weights, ("rec", "kl"))
        losses.check_reduction(rec_reduction)
        self.n_features = n_features
        self.n_action = n_action
        self.d_model = d_model
        self.weights = weights
        self.rec_reduction = rec_reduction

        sizes = LayerSizes(d_model=d_model, n_head=n_head, d_ff=d_ff, dropout=dropout)
        self.pe = SinusoidalPositionalEncoding(d_model=d_model, max_len=max_len, dropout=dropout)
        # encoder q(z | Y, a): ACTOR's muQuery / sigmaQuery per action (randn init, as ACTOR)
        self.mu_query = nn.Parameter(torch.randn(n_action, d_model))
        self.sigma_query = nn.Parameter(torch.randn(n_action, d_model))
        self.skel_embed = nn.Linear(n_features, d_model)
        self.encoder = sizes.encoder(n_layer)
        # history encoder (the adaptation)
        self.history_embed = nn.Linear(n_features, d_model)
        self.history_encoder = sizes.encoder(n_layer_history)
        # decoder p(Y | z, X, a): ACTOR's actionBiases and TransformerDecoder
        self.action_bias = nn.Parameter(torch.randn(n_action, d_model))
        dec_layer = nn.TransformerDecoderLayer(d_model, n_head, dim_feedforward=d_ff, dropout=dropout,
                                               activation="gelu", batch_first=True)
        self.decoder = nn.TransformerDecoder(dec_layer, num_layers=n_layer)
        self.final = nn.Linear(d_model, n_features)

    def posterior(self, future: Tensor, mask: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        """ACTOR's encoder over the supervised future frames.

        Args:
            future: ``(B, H, D)``.
            mask: ``(B, H)`` 1 on visible (supervised) frames.
            action: ``(B,)`` int64 labels.

        Returns:
            ``(mu, logvar)``, each ``(B, d_model)``.
        """
        visible = mask > 0  # (B, H)
        cols = visible.any(dim=0).nonzero()
        last = int(cols.max()) + 1 if cols.numel() else 1  # frames after the batch's last visible one: unused
        tokens = torch.stack([self.mu_query[action], self.sigma_query[action]], dim=1)  # (B, 2, d)
        seq = torch.cat([tokens, self.skel_embed(future[:, :last])], dim=1)  # (B, 2 + L, d)
        seq = self.pe(seq)  # ACTOR adds PE to the token positions too
        hidden = torch.cat([torch.zeros_like(visible[:, :2]), ~visible[:, :last]], dim=1)  # (B, 2 + L)
        out = self.encoder(seq, src_key_padding_mask=hidden)  # (B, 2 + L, d)
        return out[:, 0], out[:, 1]

    def decode(self, history: Tensor, action: Tensor, z: Tensor, horizon: int) -> Tensor:
        """Non-autoregressive decoder conditioned on ``z + b_a`` and the history tokens.

        Args:
            history: ``(B, N, D)``.
            action: ``(B,)`` int64 labels.
            z: ``(B, d_model)`` latent.
            horizon: frames ``H``.

        Returns:
            ``(B, H, D)``.
        """
        b, n_his, _ = history.shape
        queries = history.new_zeros(b, horizon, self.d_model)  # ACTOR: zero queries + PE
        seq = self.pe(torch.cat([self.history_embed(history), queries], dim=1))  # (B, N + H, d): one timeline
        hist_tokens = self.history_encoder(seq[:, :n_his])  # (B, N, d)
        memory = torch.cat([(z + self.action_bias[action]).unsqueeze(1), hist_tokens], dim=1)  # (B, 1 + N, d)
        out = self.decoder(seq[:, n_his:], memory)  # (B, H, d)
        return self.final(out) + history[:, -1:]  # (B, H, D), residual to x_N

    def loss(self, batch: MotionBatch, generator: torch.Generator | None) -> tuple[Tensor, dict[str, Tensor]]:
        """ACTOR loss on WAT's padded, masked futures (module docstring).

        Args:
            batch: training batch.
            generator: source of the reparameterisation noise.

        Returns:
            ``(total, terms)`` with terms ``rec`` and ``kl``, detached.
        """
        mu, logvar = self.posterior(batch.future, batch.mask, batch.action)  # (B, d) each
        eps = torch.randn(mu.shape, generator=generator, dtype=mu.dtype, device=mu.device)
        z = mu + eps * torch.exp(0.5 * logvar)
        pred = self.decode(batch.history, batch.action, z, batch.future.shape[1])  # (B, H, D)
        zeros = torch.zeros_like(mu)
        terms = {
            "rec": losses.reconstruction(pred, batch.future, batch.mask, self.rec_reduction) / pred.shape[-1],
            "kl": losses.kl_gaussians(mu, logvar, zeros, zeros).sum(),  # ACTOR sums over the batch
        }
        total = losses.weighted_sum(terms, self.weights)
        return total, {k: v.detach() for k, v in terms.items()}

    def sample(
        self, history: Tensor, action: Tensor, k: int, horizon: int, generator: torch.Generator | None
    ) -> Tensor:
        """:meth:`wat.models.predictor.Predictor.sample` with ``z ~ N(0, I)`` (ACTOR's prior).

        ``generator`` supplies the latent noise, one ``d_model``-vector per sample.
        """
        b, _, d = history.shape
        z = torch.randn((b * k, self.d_model), generator=generator, dtype=history.dtype, device=history.device)
        hist = history.repeat_interleave(k, dim=0)  # (B*K, N, D), row b's K copies contiguous
        act = action.repeat_interleave(k, dim=0)  # (B*K,)
        return self.decode(hist, act, z, horizon).reshape(b, k, horizon, d)  # (B, K, H, D)
