"""Numeric precision of a run (``trainer.precision``): ``fp32``, ``bf16`` or ``fp64``.

* ``fp32`` (default): parameters, batches, activations, losses and metrics in float32.
* ``bf16``: mixed-precision training. Parameters (the optimizer's master weights), batches and loss terms
  stay float32; the model's training forward (and so its backward) runs under :func:`torch.autocast` with
  bfloat16, so its matrix products run in bfloat16 with float32 accumulation (AMX through oneDNN on recent
  Xeons, tensor cores on CUDA). The loss functions of :mod:`wat.losses` leave autocast and promote their
  inputs to float32. Evaluation samples in float32 without autocast (:mod:`wat.evaluate`: bfloat16 noise
  in the samples moves the variance stop criterion).
* ``fp64``: everything in float64 (the official GRAB, NTU and HumanAct12 setting).

The trainer moves the model to :attr:`Precision.dtype` and wraps each training and validation-loss forward
in :meth:`Precision.autocast`.
"""

from __future__ import annotations

from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass

import torch

from wat.errors import DataError


@dataclass(frozen=True)
class Precision:
    """One ``trainer.precision`` value.

    Attributes:
        name: ``fp32``, ``bf16`` or ``fp64``.
        dtype: dtype of the parameters, batches, losses and metrics.
        compute: dtype of the model's matrix products under autocast, or None (no autocast: ``dtype``).
    """

    name: str
    dtype: torch.dtype
    compute: torch.dtype | None = None

    def autocast(self, device: torch.device | str) -> AbstractContextManager:
        """The context a forward pass runs in on ``device``: autocast to :attr:`compute`, or nothing."""
        if self.compute is None:
            return nullcontext()
        return torch.autocast(device_type=torch.device(device).type, dtype=self.compute)


PRECISIONS = {
    "fp32": Precision("fp32", torch.float32),
    "bf16": Precision("bf16", torch.float32, torch.bfloat16),
    "fp64": Precision("fp64", torch.float64),
}
"""``trainer.precision`` choices."""


def precision(name: str) -> Precision:
    """The :class:`Precision` called ``name``.

    Raises:
        DataError: an unknown name (one line naming ``trainer.precision`` and the choices).
    """
    if not isinstance(name, str) or name not in PRECISIONS:
        raise DataError(f"trainer.precision must be one of {list(PRECISIONS)}, got {name!r}")
    return PRECISIONS[name]
