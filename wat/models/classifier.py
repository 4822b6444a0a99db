"""The evaluation action classifier behind Acc and FID (official ``ActClassifier``).

How the official code uses it: ``docs/official-code.md`` ("Evaluation: accuracy", "Evaluation: FID",
"Checkpoints and shipped files").

Architecture (the official "perception" network, ``models/motion_pred.py``):

* ``x_rnn``: one-layer unidirectional ``torch.nn.GRU(n_features, nh_rnn)`` over the *whole* sequence
  (history + prediction) from a zero state;
* the GRU output is read at ONE frame per row, the frame where the motion stops (``stop``; the official
  code passes it as a one-hot ``fn`` mask over time).  The GRU is causal, so later frames are ignored;
* ``c_mlp``: per hidden size ``Linear -> (BatchNorm1d) -> ReLU -> (Dropout)``; its output (post-ReLU,
  ``nh_mlp[-1]`` = 200) is the perception feature used for FID;
* ``c_out``: ``Linear(nh_mlp[-1] -> n_action)``; softmax of it = class probabilities, argmax = Acc.

Official checkpoint layouts (``results/<dataset>_act_classifier/models/vae_0500.p``, BABEL ``vae_0100.p``,
in a clone of the official repository: a plain ``pickle.dump`` of
``{'model_dict': state_dict, 'meta': {'std': None, 'mean': None}}``, *not* a ``torch.save`` file):

* GRAB / NTU / HumanAct12: ``c_mlp.affine_layers.{i}.{weight,bias}`` (each layer a bare ``Linear``), float64;
* BABEL: ``c_mlp.affine_layers.{i}.0`` = Linear, ``c_mlp.affine_layers.{i}.1`` = BatchNorm1d (with running
  stats), trained with Dropout(0.1) after every ReLU (no parameters, so invisible in the keys), float32.

The official repository has no classifier training script; ours, for the embedded datasets, is
:func:`wat.eval_classifier.train_classifier`.
"""

from __future__ import annotations

import re
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from wat.errors import DataError
from wat.readers import read_npz, read_official_pickle, read_torch

__all__ = [
    "ActionClassifier",
    "ClassifierFileError",
    "classify",
    "load_gt_statistics",
    "official_state_dict",
]

_BABEL_DROPOUT = 0.1
"""Dropout of the official BN-layout (BABEL) classifier; not recoverable from a state dict."""

_MLP_KEY = re.compile(r"^c_mlp\.affine_layers\.(\d+)\.(0\.)?weight$")


class ClassifierFileError(DataError):
    """A missing or malformed official file (classifier or WAT checkpoint, GT statistics), one-line message."""


def _one_line(exc: BaseException) -> str:
    """First line of an exception's message (keeps our errors one line long)."""
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}"


class _ClassifierMLP(nn.Module):
    """The official ``models/mlp.py`` MLP with ReLU: ``Linear -> (BatchNorm1d) -> ReLU -> (Dropout)`` per layer.

    The submodule paths (``affine_layers.{i}`` a ``Linear``, or ``affine_layers.{i}.0`` / ``.1`` a
    ``Linear`` / ``BatchNorm1d`` pair) match the official state-dict keys exactly.
    """

    def __init__(self, *, in_dim: int, hidden: list[int], use_bn: bool, dropout: float) -> None:
        """Build the MLP.

        Args:
            in_dim: input features.
            hidden: sizes of the layers (non-empty); the output dimension is ``hidden[-1]``.
            use_bn: each layer is ``Sequential(Linear, BatchNorm1d)`` instead of a bare ``Linear``.
            dropout: dropout probability after every ReLU (0 disables it).
        """
        super().__init__()
        if not hidden:
            raise ValueError("the classifier MLP needs at least one hidden size")
        layers: list[nn.Module] = []
        last = in_dim
        for nh in hidden:
            layers.append(nn.Sequential(nn.Linear(last, nh), nn.BatchNorm1d(nh)) if use_bn else nn.Linear(last, nh))
            last = nh
        self.affine_layers = nn.ModuleList(layers)
        self.drop: nn.Module = nn.Dropout(dropout) if dropout > 0 else nn.Identity()

    def forward(self, x: Tensor) -> Tensor:
        """Apply the layers.

        Args:
            x: ``(B, in_dim)``.

        Returns:
            ``(B, hidden[-1])`` post-ReLU (and post-dropout in training mode) activations.
        """
        for layer in self.affine_layers:
            x = self.drop(torch.relu(layer(x)))
        return x


class ActionClassifier(nn.Module):
    """The official WAT action classifier ("perception" network) with a batch-first API.

    Attributes:
        n_features: pose dimension ``D`` of the input motion.
        n_action: number of classes.
        nh_rnn: GRU hidden size.
        nh_mlp: MLP layer sizes; ``nh_mlp[-1]`` is the FID feature dimension.
        use_bn: BatchNorm1d after each MLP Linear (BABEL layout).
        dropout: dropout after each MLP ReLU (training mode only).
    """

    def __init__(self, *, n_features: int, n_action: int, nh_rnn: int, nh_mlp: list[int], use_bn: bool,
                 dropout: float) -> None:
        """Build the classifier (PyTorch's default initialisation, from torch's global generator).

        Args:
            n_features: pose dimension ``D`` (GRAB 165, NTU 72, HumanAct12 66, BABEL 60).
            n_action: number of action classes.
            nh_rnn: GRU hidden size (official 128).
            nh_mlp: MLP layer sizes (official ``[300, 200]``).
            use_bn: BatchNorm1d after each MLP Linear (official: BABEL only).
            dropout: dropout probability after each MLP ReLU (official: 0.1 for BABEL, else 0).
        """
        super().__init__()
        if n_features < 1 or n_action < 1 or nh_rnn < 1 or not nh_mlp or min(nh_mlp) < 1:
            raise ValueError(f"bad classifier dims: n_features={n_features}, n_action={n_action}, "
                             f"nh_rnn={nh_rnn}, nh_mlp={nh_mlp}")
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {dropout}")
        self.n_features = int(n_features)
        self.n_action = int(n_action)
        self.nh_rnn = int(nh_rnn)
        self.nh_mlp = [int(h) for h in nh_mlp]
        self.use_bn = bool(use_bn)
        self.dropout = float(dropout)
        self.x_rnn = nn.GRU(self.n_features, self.nh_rnn, 1)
        self.c_mlp = _ClassifierMLP(in_dim=self.nh_rnn, hidden=self.nh_mlp, use_bn=self.use_bn, dropout=self.dropout)
        self.c_out = nn.Linear(self.nh_mlp[-1], self.n_action)

    @property
    def feature_dim(self) -> int:
        """Dimension of the FID feature (``nh_mlp[-1]``)."""
        return self.nh_mlp[-1]

    def features(self, motion: Tensor, stop: Tensor) -> Tensor:
        """Perception features: the MLP output at each row's stop frame (or at several stop frames per row).

        The input is cast to the model's dtype and device.  Only frames ``<= stop[b]`` influence row ``b``.
        With ``S`` stop frames per row the GRU runs once and is read at each of them.

        Args:
            motion: ``(B, T, D)`` full sequences (history followed by the prediction).
            stop: ``(B,)`` or ``(S, B)`` integer index (``0 <= stop < T``) of the frame where each motion stops.

        Returns:
            ``(B, nh_mlp[-1])`` (or ``(S, B, nh_mlp[-1])``) post-ReLU features, in the model's dtype.
        """
        if motion.dim() != 3 or motion.shape[-1] != self.n_features:
            raise ValueError(f"motion must be (B, T, {self.n_features}), got {tuple(motion.shape)}")
        b, t = motion.shape[0], motion.shape[1]
        if stop.dim() not in (1, 2) or stop.shape[-1] != b or stop.is_floating_point() or stop.is_complex():
            raise ValueError(f"stop must be an integer tensor of shape ({b},) or (S, {b}), got {stop.dtype} "
                             f"{tuple(stop.shape)}")
        w = self.c_out.weight
        if b == 0:
            return w.new_zeros((*stop.shape, self.feature_dim))
        stop = stop.to(device=w.device, dtype=torch.long)
        lo, hi = int(stop.min()), int(stop.max())
        if lo < 0 or hi >= t:
            raise ValueError(f"stop indices must lie in [0, {t - 1}], got [{lo}, {hi}]")
        x = motion[:, : hi + 1].to(device=w.device, dtype=w.dtype).transpose(0, 1)  # (T', B, D), causal GRU
        h, _ = self.x_rnn(x)  # (T', B, nh_rnn)
        h = h[stop, torch.arange(b, device=w.device)]  # (B, nh_rnn) or (S, B, nh_rnn)
        return self.c_mlp(h.reshape(-1, self.nh_rnn)).reshape(*stop.shape, self.feature_dim)

    def forward(self, motion: Tensor, stop: Tensor) -> Tensor:
        """Class logits (softmax of them = the official class probabilities).

        Args:
            motion: ``(B, T, D)`` full sequences.
            stop: ``(B,)`` integer stop frame per row.

        Returns:
            ``(B, n_action)`` logits.
        """
        return self.c_out(self.features(motion, stop))

    @classmethod
    def from_wat_checkpoint(cls, path: str | Path, *, n_action: int | None = None) -> ActionClassifier:
        """Load an official classifier checkpoint (``vae_0500.p``) strictly, inferring every dim from it.

        The file is read by :mod:`wat.readers` (a restricted unpickler / ``weights_only``): it cannot run code.

        Infers ``n_features`` and ``nh_rnn`` from ``x_rnn.weight_ih_l0`` (``(3 nh_rnn, D)``), ``nh_mlp`` and
        the layout (bare ``Linear`` = ``affine_layers.i`` vs the BABEL ``Linear``/``BatchNorm1d`` pair =
        ``affine_layers.i.0``/``.1``) from the ``c_mlp`` keys, ``n_action`` from ``c_out.weight``, and the
        dtype from the GRU weights (float64, BABEL float32).  Dropout cannot be read from a state dict:
        the BN layout gets the official BABEL 0.1, the plain layout 0 (irrelevant in eval mode).
        Both plain pickles (the official files) and ``torch.save`` files holding the same dict are read.

        Args:
            path: the checkpoint file.
            n_action: if given, the number of classes the caller expects (checked against the file).

        Returns:
            The classifier on CPU, in the checkpoint's dtype, in eval mode.

        Raises:
            ClassifierFileError: missing/unreadable file, no ``model_dict``, or keys/shapes that do not
                form the official architecture.
        """
        path = Path(path)
        sd = official_state_dict(path)
        dims = _infer_dims(sd, path)
        if n_action is not None and n_action != dims["n_action"]:
            raise ClassifierFileError(f"{path}: checkpoint has {dims['n_action']} actions, expected {n_action}")
        dtype = sd["x_rnn.weight_ih_l0"].dtype
        with torch.device("meta"):  # no initialisation work and no draw from the global generator
            model = cls(**dims)
        expected = model.state_dict()
        missing = sorted(set(expected) - set(sd))
        unexpected = sorted(set(sd) - set(expected))
        if missing or unexpected:
            raise ClassifierFileError(f"{path}: state dict does not match the official classifier layout (missing "
                                      f"keys: {short_list(missing)}; unexpected keys: {short_list(unexpected)})")
        bad = [f"{k} {tuple(sd[k].shape)} != {tuple(v.shape)}" for k, v in expected.items()
               if tuple(sd[k].shape) != tuple(v.shape)]
        if bad:
            raise ClassifierFileError(f"{path}: unexpected tensor shapes: {short_list(bad)}")
        model = model.to_empty(device="cpu").to(dtype=dtype)
        try:
            model.load_state_dict(sd, strict=True)
        except RuntimeError as exc:  # pragma: no cover - guarded by the checks above
            raise ClassifierFileError(f"{path}: strict load failed ({_one_line(exc)})") from exc
        return model.eval()


def short_list(items: list[str], n: int = 4) -> str:
    """Comma-separated list, truncated after ``n`` items."""
    if not items:
        return "none"
    head = ", ".join(items[:n])
    return head if len(items) <= n else f"{head}, ... ({len(items)} in all)"


def official_state_dict(path: Path) -> dict[str, Tensor]:
    """The ``model_dict`` of an official checkpoint file (the classifiers' and WAT's ``vae_NNNN.p``).

    The official files are plain pickles of ``{"model_dict": state_dict, "meta": ...}``; a ``torch.save``
    file holding the same dict is read too. The state dict is validated to be tensors.
    """
    if not path.is_file():
        raise ClassifierFileError(f"checkpoint not found: {path} (the official files are "
                                  "results/<name>/models/vae_NNNN.p in a clone of the WAT repository)")
    try:  # nothing here can run code: wat.readers
        if zipfile.is_zipfile(path):
            obj: Any = read_torch(path)
        else:
            obj = read_official_pickle(path)  # the official files: pickle.dump of the checkpoint dict
            if isinstance(obj, int):  # legacy (pre-1.6, non-zip) torch.save: starts with a pickled magic number
                obj = read_torch(path)
    except DataError as exc:
        raise ClassifierFileError(str(exc)) from None
    if not isinstance(obj, Mapping) or "model_dict" not in obj:
        what = (f"a dict with keys {short_list(sorted(map(str, obj)))}" if isinstance(obj, Mapping)
                else type(obj).__name__)
        raise ClassifierFileError(f"{path}: not a WAT checkpoint (expected a dict with 'model_dict', got {what})")
    meta = obj.get("meta")
    if isinstance(meta, Mapping) and any(meta.get(k) is not None for k in ("mean", "std")):
        raise ClassifierFileError(f"{path}: checkpoint carries input normalisation (meta mean/std), which the "
                                  "official classifiers do not use and this loader does not apply")
    sd = obj["model_dict"]
    if not isinstance(sd, Mapping) or not all(isinstance(v, Tensor) for v in sd.values()):
        raise ClassifierFileError(f"{path}: 'model_dict' is not a state dict of tensors")
    return {str(k): v for k, v in sd.items()}


def _infer_dims(sd: Mapping[str, Tensor], path: Path) -> dict[str, Any]:
    """Constructor kwargs of :class:`ActionClassifier` read off an official state dict's shapes."""
    for k in ("x_rnn.weight_ih_l0", "x_rnn.weight_hh_l0", "c_out.weight"):
        if k not in sd:
            raise ClassifierFileError(f"{path}: missing key '{k}' (not an official WAT classifier state dict)")
    w_ih, w_hh, w_out = sd["x_rnn.weight_ih_l0"], sd["x_rnn.weight_hh_l0"], sd["c_out.weight"]
    if w_ih.dim() != 2 or w_ih.shape[0] % 3 or w_hh.shape != (w_ih.shape[0], w_ih.shape[0] // 3):
        raise ClassifierFileError(f"{path}: GRU weights {tuple(w_ih.shape)} / {tuple(w_hh.shape)} are not a "
                                  "one-layer GRU's (3 h, D) / (3 h, h)")
    layers: dict[int, tuple[bool, int]] = {}
    for k, v in sd.items():
        m = _MLP_KEY.match(k)
        if m:
            layers[int(m.group(1))] = (m.group(2) is not None, int(v.shape[0]))
    if sorted(layers) != list(range(len(layers))) or not layers:
        raise ClassifierFileError(f"{path}: c_mlp.affine_layers indices {sorted(layers)} are not 0..L-1")
    bn = {b for b, _ in layers.values()}
    if len(bn) != 1:
        raise ClassifierFileError(f"{path}: c_mlp mixes plain and Linear/BatchNorm layer layouts")
    use_bn = bn.pop()
    if w_out.dim() != 2:
        raise ClassifierFileError(f"{path}: c_out.weight has shape {tuple(w_out.shape)}, expected (A, F)")
    return {"n_features": int(w_ih.shape[1]), "n_action": int(w_out.shape[0]), "nh_rnn": int(w_hh.shape[1]),
            "nh_mlp": [layers[i][1] for i in range(len(layers))], "use_bn": use_bn,
            "dropout": _BABEL_DROPOUT if use_bn else 0.0}


def load_gt_statistics(path: str | Path) -> dict[str, Any]:
    """Read an official ground-truth feature file (``results/<dataset>_act_classifier/results/epo500_seed0_*.npz``).

    The file (its ``data`` entry is a pickled dict, read by :func:`wat.readers.read_npz` without running
    code) holds ``mu``, ``cov``, an overall ``accuracy`` and one dict per action name with ``feat``,
    ``label_est`` (softmax probabilities), ``label_gt`` and ``accuracy``.

    Note:
        ``cov`` is the official **non-centred second moment** ``feats.T @ feats / N`` (``E[f f^T]``), not
        the covariance; the official FID builds the generated statistics the same way, so use it with
        ``wat.metrics.fid`` in ``centered=False`` ("paper") mode.  For the standard FID compute the
        covariance from ``feats``.

    Args:
        path: the ``.npz`` file.

    Returns:
        ``{"mu": (F,), "cov": (F, F), "feats": (N, F), "labels": (N,) int64, "probs": (N, A),
        "actions": list of action names, "accuracy": float in [0, 1]}``; arrays float64, rows
        concatenated over actions in the file's order.

    Raises:
        ClassifierFileError: missing file or a field missing / of the wrong shape.
    """
    path = Path(path)
    if not path.is_file():
        raise ClassifierFileError(f"GT feature statistics file not found: {path} (the official files are "
                                  "results/<dataset>_act_classifier/results/epo<N>_seed0_{train,test}.npz in a clone "
                                  "of the WAT repository)")
    try:
        arrays = read_npz(path)  # its dict is a pickled object array: read without running code
    except DataError as exc:
        raise ClassifierFileError(str(exc)) from None
    if "data" not in arrays or arrays["data"].dtype != object or arrays["data"].shape != ():
        raise ClassifierFileError(f"{path}: not an official GT feature file (no 'data' entry holding a dict)")
    data = arrays["data"].item()
    if not isinstance(data, Mapping) or not {"mu", "cov", "accuracy"} <= set(data):
        raise ClassifierFileError(f"{path}: 'data' must be a dict with 'mu', 'cov', 'accuracy' and one entry "
                                  "per action")
    actions = [str(k) for k, v in data.items() if isinstance(v, Mapping)]
    if not actions:
        raise ClassifierFileError(f"{path}: no per-action entries in 'data'")
    feats, labels, probs = [], [], []
    for k, v in data.items():
        if not isinstance(v, Mapping):
            continue
        miss = [f for f in ("feat", "label_gt", "label_est") if f not in v]
        if miss:
            raise ClassifierFileError(f"{path}: action '{k}' lacks {miss}")
        feats.append(np.asarray(v["feat"], dtype=np.float64))
        labels.append(np.asarray(v["label_gt"]).astype(np.int64).reshape(-1))
        probs.append(np.asarray(v["label_est"], dtype=np.float64))
    f = np.concatenate(feats)
    lab = np.concatenate(labels)
    pr = np.concatenate(probs)
    mu = np.asarray(data["mu"], dtype=np.float64).reshape(-1)
    cov = np.asarray(data["cov"], dtype=np.float64)
    d = f.shape[1] if f.ndim == 2 else -1
    if f.ndim != 2 or mu.shape != (d,) or cov.shape != (d, d) or lab.shape != (len(f),) or len(pr) != len(f):
        raise ClassifierFileError(f"{path}: inconsistent shapes (feat {f.shape}, mu {mu.shape}, cov {cov.shape}, "
                                  f"label_gt {lab.shape}, label_est {pr.shape})")
    acc = float(np.asarray(data["accuracy"], dtype=np.float64).reshape(-1)[0])
    return {"mu": mu, "cov": cov, "feats": f, "labels": lab, "probs": pr, "actions": actions, "accuracy": acc}


@torch.no_grad()
def classify(model: ActionClassifier, motion: Tensor, stop: Tensor, batch: int) -> tuple[Tensor, Tensor]:
    """Perception features and logits of many sequences, ``batch`` rows at a time, in eval mode.

    The model's train/eval mode is restored afterwards.

    Args:
        model: the classifier.
        motion: ``(N, T, D)`` full sequences (cast chunk by chunk to the model's dtype and device).
        stop: ``(N,)`` integer stop frame per row, or ``(S, N)``: ``S`` frames per row, read from one GRU pass.
        batch: rows per forward pass.

    Returns:
        ``feats (..., N, nh_mlp[-1])`` and ``logits (..., N, n_action)`` (``...`` = ``S`` for a 2-D ``stop``),
        float64 on CPU, in the rows' order.

    The rows are processed in the order of their (latest) stop frames, so each chunk runs the GRU only up to
    its own latest stop (:meth:`ActionClassifier.features`) rather than the latest of all; a row's result does
    not depend on which rows share its chunk (eval mode).
    """
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    if motion.shape[0] != stop.shape[-1]:
        raise ValueError(f"motion has {motion.shape[0]} rows but stop has {stop.shape[-1]}")
    lead = tuple(stop.shape[:-1])
    was_training = model.training
    model.eval()
    try:
        feats, logits = [], []
        latest = stop.to("cpu").reshape(-1, stop.shape[-1]).amax(0) if stop.numel() else stop.reshape(-1)  # (N,)
        order = torch.argsort(latest, stable=True)  # (N,) rows by it
        for i in range(0, motion.shape[0], batch):
            rows = order[i : i + batch]
            f = model.features(motion[rows.to(motion.device)], stop[..., rows.to(stop.device)])
            logits.append(model.c_out(f).to(device="cpu", dtype=torch.float64))
            feats.append(f.to(device="cpu", dtype=torch.float64))
    finally:
        model.train(was_training)
    if not feats:
        return (torch.zeros(*lead, 0, model.feature_dim, dtype=torch.float64),
                torch.zeros(*lead, 0, model.n_action, dtype=torch.float64))
    inverse = torch.argsort(order)  # (N,) back to the rows' order
    d = len(lead)  # the row axis of each chunk's output
    return torch.cat(feats, d).index_select(d, inverse), torch.cat(logits, d).index_select(d, inverse)
