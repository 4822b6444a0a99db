"""The evaluation "classifier" network: the action classifier behind Acc and FID, and its GT statistics.

Two sources, chosen by the dataset config:

* ``dataset.official_classifier`` set (the real datasets): the authors' checkpoint
  ``classifier_epochN.p`` and their GT statistics ``gt_features_{train,test}.npz`` are loaded from
  that folder (``shared/wat-official/<dataset>`` by default, env ``WAT_OFFICIAL_DIR``), so a user with
  the real data gets the paper's exact Acc/FID network.
* otherwise (the embedded presets): a classifier of the official architecture is trained on the
  ground-truth training motions, once per dataset fingerprint (hash of the data files and the
  classifier settings) and cached under ``<output_dir>/classifiers/``; every run of that dataset
  shares it. Its GT statistics are computed from the GT train / test motions with it, and its own test
  accuracy is reported.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from wat.data.dataset import DataError, MotionDataset
from wat.metrics import accuracy, feature_statistics
from wat.models.classifier import ActionClassifier, classify, load_gt_statistics, train_classifier

log = logging.getLogger(__name__)


@dataclass
class EvalClassifier:
    """The classifier and the GT feature statistics FID compares against.

    Attributes:
        model: the classifier (eval mode).
        gt: ``{"train": (mu, sigma), "test": (mu, sigma)}`` in the configured FID mode.
        centered: FID mode: False = the official non-centred second moment ("paper"), True = covariance.
        info: provenance and the classifier's own accuracy.
    """

    model: ActionClassifier
    gt: dict[str, tuple[np.ndarray, np.ndarray]]
    centered: bool
    info: dict[str, Any]


def gt_motions(ds: MotionDataset, max_len: int) -> tuple[Tensor, Tensor, Tensor]:
    """Every GT sequence of ``ds`` padded to ``max_len`` (last pose repeated), its last frame, its label."""
    motions, stops, labels = [], [], []
    for ai, a in enumerate(ds.actions):
        for s in ds.sequences[a]:
            pad = np.concatenate([s, np.repeat(s[-1:], max_len - len(s), axis=0)])
            motions.append(pad)
            stops.append(len(s) - 1)
            labels.append(ai)
    return torch.from_numpy(np.stack(motions)), torch.tensor(stops), torch.tensor(labels)


def _gt_sampler(ds: MotionDataset, max_len: int, batch: int):
    motion, stop, label = gt_motions(ds, max_len)

    def sample(rng: np.random.Generator) -> tuple[Tensor, Tensor, Tensor]:
        idx = torch.from_numpy(rng.integers(len(label), size=batch))
        return motion[idx], stop[idx], label[idx]

    return sample


def fingerprint(train: MotionDataset, test: MotionDataset, settings: Mapping[str, Any]) -> str:
    """Hash of both split files' bytes and the classifier settings."""
    h = hashlib.sha256(json.dumps(dict(settings), sort_keys=True, default=str).encode())
    for p in (train.path, test.path):
        h.update(p.read_bytes())
    return h.hexdigest()[:12]


def _stats(model: ActionClassifier, ds: MotionDataset, max_len: int, centered: bool, batch: int) -> dict[str, Any]:
    motion, stop, label = gt_motions(ds, max_len)
    feats, logits = classify(model, motion.to(next(model.parameters()).dtype), stop, batch)
    mu, sigma = feature_statistics(feats, centered=centered)
    return {"mu": mu, "sigma": sigma, "accuracy": 100.0 * accuracy(logits, label)}


def load_eval_classifier(ds_cfg: Mapping[str, Any], train: MotionDataset, test: MotionDataset, output_dir: str,
                    centered: bool, tracker: Any) -> EvalClassifier:
    """The classifier and GT statistics for this dataset (see the module docstring)."""
    c = ds_cfg["classifier"]
    off = ds_cfg.get("official_classifier")
    if off:
        folder = Path(str(off)).expanduser().resolve()
        ckpts = sorted(folder.glob("classifier_epoch*.p"))
        if not ckpts:
            raise DataError(f"{folder}: no classifier_epoch*.p (the official WAT classifier); set "
                            "dataset.official_classifier or WAT_OFFICIAL_DIR")
        model = ActionClassifier.from_wat_checkpoint(ckpts[-1])
        gt = {}
        for split in ("train", "test"):
            g = load_gt_statistics(folder / f"gt_features_{split}.npz")
            gt[split] = (g["mu"], g["cov"]) if not centered else feature_statistics(g["feats"], centered=True)
        return EvalClassifier(model, gt, centered, {"source": str(ckpts[-1])})
    max_len = int(ds_cfg["max_len"])
    fp = fingerprint(train, test, c)
    folder = Path(output_dir) / "classifiers" / f"{ds_cfg['name']}-{fp}"
    ck = folder / "classifier.pt"
    torch.manual_seed(int(c["seed"]))  # initialisation of a classifier that is trained below
    model = ActionClassifier(n_features=train.n_features, n_action=len(train.actions), nh_rnn=int(c["nh_rnn"]),
                             nh_mlp=list(c["nh_mlp"]), use_bn=bool(c["use_bn"]), dropout=float(c["dropout"]))
    if ck.exists():
        state = torch.load(ck, map_location="cpu", weights_only=False)
        model.load_state_dict(state["model"])
        info = state["info"]
        log.info("classifier %s (cached; its test accuracy %.1f %%)", ck, info["test_accuracy"])
    else:
        folder.mkdir(parents=True, exist_ok=True)
        log.info("training the evaluation classifier for %s (cached afterwards in %s)", ds_cfg["name"], folder)
        losses = train_classifier(model, _gt_sampler(train, max_len, int(c["batch_size"])), epochs=int(c["epochs"]),
                                  epochs_fix=int(c["epochs_fix"]), steps_per_epoch=int(c["steps_per_epoch"]),
                                  lr=float(c["lr"]), seed=int(c["seed"]), progress=False)
        model.eval()
        info = {"dataset": ds_cfg["name"], "fingerprint": fp, "final_loss": losses[-1],
                "train_accuracy": _stats(model, train, max_len, False, 256)["accuracy"],
                "test_accuracy": _stats(model, test, max_len, False, 256)["accuracy"]}
        tmp = ck.with_suffix(".tmp")
        torch.save({"model": model.state_dict(), "info": info, "settings": dict(c)}, tmp)
        tmp.replace(ck)
        (folder / "info.json").write_text(json.dumps(info, indent=1))
        log.info("classifier trained: train acc %.1f %%, test acc %.1f %%", info["train_accuracy"],
                 info["test_accuracy"])
    model.eval()
    gt = {}
    for split, d in (("train", train), ("test", test)):
        s = _stats(model, d, max_len, centered, 256)
        gt[split] = (s["mu"], s["sigma"])
    tracker.log_metrics({"classifier_test_acc": info["test_accuracy"], "classifier_train_acc": info["train_accuracy"]})
    return EvalClassifier(model, gt, centered, {"source": str(ck), **info})
