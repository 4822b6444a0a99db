"""Action-recognition accuracy of generated motions (paper Sec. 4.2, metric (2))."""

from __future__ import annotations

from torch import Tensor

__all__ = ["accuracy"]


def accuracy(logits: Tensor, labels: Tensor) -> float:
    """Fraction of rows whose argmax class equals the label.

    The paper reports it ×100 (percent); scaling is the caller's job.  A tie in the argmax takes
    the first maximal class (the official code counts any tie that includes the label as a hit,
    ``docs/official-code.md`` ("Evaluation: accuracy"); negligible with float logits).

    Args:
        logits: ``(N, A)`` class scores of the pretrained classifier (logits or probabilities).
        labels: ``(N,)`` int conditioning action labels.

    Returns:
        Accuracy in ``[0, 1]`` as a Python float.
    """
    if logits.dim() != 2 or labels.reshape(-1).numel() != logits.shape[0] or logits.shape[0] == 0:
        raise ValueError(f"expected (N, A) logits and (N,) labels with N >= 1, got {tuple(logits.shape)}")
    pred = logits.argmax(dim=1)
    return float((pred == labels.reshape(-1).to(pred.device)).double().mean())
