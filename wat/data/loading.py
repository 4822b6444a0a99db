"""From a ``dataset`` config node to loaded splits (generating the embedded dataset when needed)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from wat.data.dataset import DataError, MotionDataset
from wat.data.synthetic import SyntheticSpec, ensure_synthetic
from wat.data.training_sampler import TrainingSampler


def synthetic_spec(ds: Mapping[str, Any]) -> SyntheticSpec:
    """The :class:`SyntheticSpec` of a dataset config whose ``synthetic`` node is set."""
    gen = dict(ds["synthetic"])
    return SyntheticSpec(
        name=ds["name"], actions=tuple(ds["actions"]), fps=int(ds["fps"]), min_len=int(ds["min_len"]),
        max_len=int(ds["max_len"]), t_his=int(ds["t_his"]), variant=ds["variant"],
        candidate_window_fraction=float(ds["sampler"]["window_fraction"]),
        candidate_window_min=int(ds["sampler"]["window_min"]),
        transition_frames=tuple(gen.pop("transition_frames")),  # type: ignore[arg-type]
        **gen,
    )


def split_paths(ds: Mapping[str, Any], data_dir: str) -> dict[str, tuple[Path, Path | None]]:
    """``{split: (data file, transition file or None)}``; generates the synthetic dataset if configured."""
    if ds.get("synthetic") is not None:
        spec = synthetic_spec(ds)
        folder = ensure_synthetic(spec, data_dir)
        has_tr = spec.transition_pairs > 0
        return {s: (folder / f"{spec.name}_{s}.npz", folder / f"{spec.name}_transi_{s}.npz" if has_tr else None)
                for s in ("train", "test")}
    if ds.get("file") is None:
        raise DataError(f"dataset '{ds['name']}': set dataset.file (a path with '{{split}}') or dataset.synthetic")
    tr = ds.get("transition_file")
    return {s: (Path(str(ds["file"]).format(split=s)), None if tr is None else Path(str(tr).format(split=s)))
            for s in ("train", "test")}


def load_split(ds: Mapping[str, Any], data_dir: str, split: str, with_transitions: bool) -> MotionDataset:
    """Load one split of the configured dataset.

    Args:
        ds: the resolved ``dataset`` config node.
        data_dir: root of the data directory (``paths.data_dir``).
        split: ``train`` or ``test``.
        with_transitions: also load the transition file (gt-transi).
    """
    path, tr = split_paths(ds, data_dir)[split]
    return MotionDataset(
        path=str(path), split=split, variant=ds["variant"], stored_dim=int(ds["stored_dim"]),
        feature_index=None if ds.get("feature_index") is None else list(ds["feature_index"]),
        actions=list(ds["actions"]), t_his=int(ds["t_his"]), max_len=int(ds["max_len"]),
        transition_path=str(tr) if (with_transitions and tr is not None) else None,
        source=str(ds["source"]), config_key="dataset.file",
    )


def make_sampler(dataset: MotionDataset, ds: Mapping[str, Any]) -> TrainingSampler:
    """The weakly-supervised sampler configured by ``ds.sampler`` over ``dataset``."""
    s = dict(ds["sampler"])
    return TrainingSampler(dataset, max_len=int(ds["max_len"]), **s)
