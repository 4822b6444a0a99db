"""The one dataset class over the official WAT preprocessed schema.

Both variants of the official files are read by the same code (``docs/official-code.md``, "Data files"):

* ``arrays`` (GRAB, NTU, HumanAct12): ``data`` = action -> list of ``(T, D_stored)`` arrays;
* ``dicts`` (BABEL): ``data`` = action -> list of dicts with the poses under ``'poses'``;

plus ``data_cand`` (``'<action>_<idx>'`` -> action' -> candidate indices, best first) and, optionally, a
transition file (BABEL ``babel_transi_*``: name -> list of ``{'poses', 'frame_split', 'act'}``).
Every per-dataset difference (dims, the 156 -> 60 / 72 -> 66 slicing, lengths, action list) is a
config field; nothing branches on the dataset's name.

Validation raises :class:`DataError` with a one-line message naming the file, the field and the fix.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wat.errors import DataError
from wat.readers import read_npz


@dataclass(frozen=True)
class TransitionSequence:
    """A real two-action sequence (gt-transi ablation).

    Attributes:
        poses: ``(T, D)`` modelled poses.
        raw: ``(T, D_stored)`` stored poses.
        frame_split: frame indices ``[start, transition start, next action start, (end)]``.
        acts: labels, e.g. ``['walk', 'transition', 'sit']``.
    """

    poses: np.ndarray
    raw: np.ndarray
    frame_split: tuple[int, ...]
    acts: tuple[str, ...]


def _load_npz(path: Path, what: str, source: str, config_key: str) -> dict[str, object]:
    if not path.is_file():
        raise DataError(
            f"{what} file not found: {path} (get it from {source}; then set {config_key} or paths.data_dir)"
        )
    return read_npz(path)  # object arrays through a restricted unpickler: a downloaded file cannot run code


def _item(arrays: dict[str, object], key: str, path: Path) -> object:
    if key not in arrays:
        raise DataError(f"{path}: missing key '{key}' (keys: {sorted(arrays)}); the official format needs it")
    value = arrays[key]
    if isinstance(value, np.ndarray) and value.dtype == object and value.shape == ():
        return value.item()
    return value


class MotionDataset:
    """One split of a motion dataset in the official WAT schema.

    Args:
        path: the split's ``.npz`` file.
        split: ``train`` or ``test`` (for messages).
        variant: ``arrays`` or ``dicts`` (pose arrays stored under ``'poses'``).
        stored_dim: dimension of the stored pose vectors (GRAB 165, NTU/HumanAct12 72, BABEL 156).
        feature_index: stored dims that are modelled (BABEL's 60 of 156, HumanAct12's first 66);
            None models all.
        actions: configured action names (keys of ``data``); extra actions in the file are ignored.
        t_his: history length.
        max_len: longest allowed sequence (the horizon is derived from it).
        transition_path: optional transition file; None disables.
        source: where the authors distribute the file (for the missing-file message).
        config_key: config key that points at the file (for messages).

    Attributes:
        sequences: action -> list of ``(T, D)`` float32 modelled poses.
        raw: action -> list of ``(T, D_stored)`` stored poses (the nearest-frame search runs on these,
            as the official code does).
        candidates: ``'<action>_<idx>'`` -> action' -> int64 candidate indices, best first.
        transitions: real transition sequences (empty unless ``transition_path`` is given).
        subjects: action -> ``(n,)`` subject id of each sequence, where the file has the optional
            ``subjects`` key (the embedded dataset does; the authors' preprocessed files do not), else None.
    """

    def __init__(self, *, path: str, split: str, variant: str, stored_dim: int, feature_index: list[int] | None,
                 actions: list[str], t_his: int, max_len: int, transition_path: str | None, source: str,
                 config_key: str) -> None:
        if variant not in ("arrays", "dicts"):
            raise DataError(f"dataset.variant must be 'arrays' or 'dicts', got {variant!r}")
        self.path = Path(path)
        self.split = split
        self.actions = list(actions)
        self.t_his = t_his
        self.max_len = max_len
        self.stored_dim = stored_dim
        self.feature_index = None if feature_index is None else np.asarray(list(feature_index), dtype=np.int64)
        if self.feature_index is not None and (self.feature_index.min() < 0 or self.feature_index.max() >= stored_dim):
            raise DataError(f"dataset.feature_index must index into the {stored_dim} stored dims")
        arrays = _load_npz(self.path, f"{split} data", source, config_key)
        data = _item(arrays, "data", self.path)
        cand = _item(arrays, "data_cand", self.path)
        if not isinstance(data, dict):
            raise DataError(f"{self.path}: 'data' must be a dict action -> list of sequences, "
                            f"got {type(data).__name__}")
        if not isinstance(cand, dict):
            raise DataError(f"{self.path}: 'data_cand' must be a dict, got {type(cand).__name__}")
        missing = [a for a in self.actions if a not in data]
        if missing:
            raise DataError(
                f"{self.path}: configured action(s) {missing} absent from 'data' (file has {sorted(data)}); "
                "fix dataset.actions"
            )
        self.raw = {a: [self._pose_array(s, a, i, variant) for i, s in enumerate(data[a])] for a in self.actions}
        self.sequences = {a: [self._model_view(s) for s in self.raw[a]] for a in self.actions}
        self.candidates = self._check_candidates(cand)
        self.transitions = [] if transition_path is None else self._load_transitions(Path(transition_path), source)
        self.subjects = self._check_subjects(arrays.get("subjects"))

    def subset(self, keep: dict[str, np.ndarray], split: str, with_transitions: bool) -> MotionDataset:
        """A copy holding only the sequences ``keep[action]`` (indices into this split), renumbered.

        ``data_cand`` is restricted to the kept sequences and re-indexed, so candidates never point
        outside the subset (a validation split carved from training subjects pairs only among itself).

        Args:
            keep: action -> int64 indices of the sequences to keep, in the order they keep.
            split: the subset's name (for messages), e.g. ``val``.
            with_transitions: keep this split's real transition sequences (else none).
        """
        out = copy.copy(self)
        out.split = split
        keep = {a: np.asarray(keep[a], dtype=np.int64) for a in self.actions}
        new_index = {a: {int(old): new for new, old in enumerate(keep[a])} for a in self.actions}
        out.raw = {a: [self.raw[a][i] for i in keep[a]] for a in self.actions}
        out.sequences = {a: [self.sequences[a][i] for i in keep[a]] for a in self.actions}
        out.candidates = {
            f"{a}_{new}": {b: np.array([new_index[b][int(c)] for c in self.candidates[f"{a}_{old}"][b]
                                        if int(c) in new_index[b]], dtype=np.int64) for b in self.actions}
            for a in self.actions for new, old in enumerate(keep[a])}
        out.subjects = None if self.subjects is None else {a: self.subjects[a][keep[a]] for a in self.actions}
        out.transitions = list(self.transitions) if with_transitions else []
        return out

    # -- validation -------------------------------------------------------------------------------
    def _pose_array(self, seq: object, action: str, idx: int, variant: str) -> np.ndarray:
        where = f"{self.path}: data['{action}'][{idx}]"
        if variant == "dicts":
            if not isinstance(seq, dict) or "poses" not in seq:
                raise DataError(f"{where} must be a dict with key 'poses' (dataset.variant=dicts); "
                                "set dataset.variant=arrays for plain arrays")
            seq = seq["poses"]
        elif isinstance(seq, dict):
            raise DataError(f"{where} is a dict; set dataset.variant=dicts for BABEL-style files")
        arr = np.asarray(seq)
        if arr.ndim != 2 or arr.shape[1] != self.stored_dim:
            raise DataError(f"{where} has shape {arr.shape}, expected (T, {self.stored_dim}); "
                            "fix dataset.stored_dim or the file")
        if not np.issubdtype(arr.dtype, np.floating):
            raise DataError(f"{where} has dtype {arr.dtype}, expected floating point poses")
        if not np.isfinite(arr).all():
            raise DataError(f"{where} contains NaN or Inf; clean the file")
        if len(arr) < self.t_his + 1:
            raise DataError(f"{where} has {len(arr)} frames, fewer than t_his + 1 = {self.t_his + 1}; "
                            "drop it or lower dataset.t_his")
        if len(arr) > self.max_len:
            raise DataError(f"{where} has {len(arr)} frames, more than dataset.max_len = {self.max_len}; "
                            "filter the file or raise dataset.max_len")
        return arr.astype(np.float32, copy=False)

    def _model_view(self, raw: np.ndarray) -> np.ndarray:
        return raw if self.feature_index is None else np.ascontiguousarray(raw[:, self.feature_index])

    def _check_candidates(self, cand: dict) -> dict[str, dict[str, np.ndarray]]:
        out: dict[str, dict[str, np.ndarray]] = {}
        for a in self.actions:
            for i in range(len(self.raw[a])):
                key = f"{a}_{i}"
                if key not in cand:
                    raise DataError(f"{self.path}: data_cand has no entry '{key}'; rebuild it with "
                                    "python -m wat.data.candidates")
                entry = {}
                for b in self.actions:
                    if b not in cand[key]:
                        raise DataError(f"{self.path}: data_cand['{key}'] has no list for action '{b}'; rebuild it "
                                        "with python -m wat.data.candidates")
                    idx = np.asarray(cand[key][b], dtype=np.int64).reshape(-1)
                    if idx.size and (idx.min() < 0 or idx.max() >= len(self.raw[b])):
                        raise DataError(f"{self.path}: data_cand['{key}']['{b}'] points outside data['{b}'] "
                                        f"(0..{len(self.raw[b]) - 1}); rebuild it with "
                                        "python -m wat.data.candidates")
                    entry[b] = idx
                out[key] = entry
        return out

    def _check_subjects(self, subjects: object) -> dict[str, np.ndarray] | None:
        if subjects is None:
            return None
        if isinstance(subjects, np.ndarray) and subjects.dtype == object and subjects.shape == ():
            subjects = subjects.item()
        if not isinstance(subjects, dict) or any(len(subjects.get(a, ())) != len(self.raw[a]) for a in self.actions):
            raise DataError(f"{self.path}: 'subjects' must map every action to one subject id per sequence")
        return {a: np.asarray(subjects[a], dtype=np.int64) for a in self.actions}

    def _load_transitions(self, path: Path, source: str) -> list[TransitionSequence]:
        arrays = _load_npz(path, f"{self.split} transition", source, "dataset.transition_file")
        data = _item(arrays, "data", path)
        if not isinstance(data, dict):
            raise DataError(f"{path}: 'data' must be a dict name -> list of transition dicts")
        out = []
        allowed = set(self.actions) | {"transition"}
        for name, seqs in data.items():
            for i, s in enumerate(seqs):
                where = f"{path}: data['{name}'][{i}]"
                if not isinstance(s, dict) or not {"poses", "frame_split", "act"} <= set(s):
                    raise DataError(f"{where} must be a dict with keys 'poses', 'frame_split', 'act'")
                acts = tuple(str(a) for a in s["act"])
                if not set(acts) <= allowed:
                    continue  # involves actions outside the configured list (as the official loader)
                raw = np.asarray(s["poses"])
                if raw.ndim != 2 or raw.shape[1] != self.stored_dim or not np.isfinite(raw).all():
                    raise DataError(f"{where}: poses must be finite with shape (T, {self.stored_dim})")
                split = tuple(int(f) for f in s["frame_split"])
                if len(split) < 3 or not all(0 <= f <= len(raw) for f in split) or list(split) != sorted(split):
                    raise DataError(f"{where}: frame_split {split} must be increasing frame indices "
                                    "within the sequence")
                raw = raw.astype(np.float32, copy=False)
                out.append(TransitionSequence(self._model_view(raw), raw, split, acts))
        return out

    # -- summaries --------------------------------------------------------------------------------
    @property
    def n_features(self) -> int:
        """Modelled pose dimension ``D``."""
        return self.stored_dim if self.feature_index is None else len(self.feature_index)

    def __len__(self) -> int:
        return sum(len(v) for v in self.sequences.values())

    def lengths(self) -> dict[str, np.ndarray]:
        """Sequence lengths per action."""
        return {a: np.array([len(s) for s in seqs]) for a, seqs in self.sequences.items()}

    def padded(self, length: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every sequence followed by its last pose repeated up to ``length`` frames, actions in order.

        What a perfect prediction of the whole sequence looks like once it has come to rest (the static
        frames training adds as padding P), so the classifier, its GT statistics and the GT oracle of the
        stop criterion all read the same arrays.

        Returns:
            ``(N, length, D)`` float32 motions, ``(N,)`` int64 index of each one's recorded last frame,
            ``(N,)`` int64 action labels.

        Raises:
            ValueError: a sequence is longer than ``length``.
        """
        seqs = [(ai, s) for ai, a in enumerate(self.actions) for s in self.sequences[a]]
        if max(len(s) for _, s in seqs) > length:
            raise ValueError(f"{self.path}: a sequence is longer than {length} frames")
        motion = np.stack([np.concatenate([s, np.repeat(s[-1:], length - len(s), axis=0)]) for _, s in seqs])
        return motion, np.array([len(s) - 1 for _, s in seqs]), np.array([ai for ai, _ in seqs])
