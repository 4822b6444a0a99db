"""CVAE backbones: each provides ``posterior``, ``prior`` and ``decode`` for :class:`wat.models.cvae.WAT`.

* :class:`RNNBackbone` -- the official GRU model (``ActVAE``, paper Fig. 3a).
* :class:`TransformerBackbone` -- the token/pseudo-self-attention Transformer (paper Fig. 3b).
"""

from wat.models.backbones.rnn import RNNBackbone
from wat.models.backbones.transformer import TransformerBackbone

__all__ = ["RNNBackbone", "TransformerBackbone"]
