"""The evaluation classifier behind Acc and FID, and the ground-truth feature statistics FID compares against.

Two sources, chosen by the dataset config:

* ``dataset.official_classifier`` set (the real datasets): the authors' checkpoint
  ``models/vae_0500.p`` and their GT statistics ``results/epo500_seed0_{train,test}.npz`` (BABEL:
  epoch 100) are read in place from ``results/<dataset>_act_classifier`` of a clone of the official
  repository (``paths.official_dir``, environment ``WAT_OFFICIAL_DIR``; :func:`official_files`), so a
  user with the real data gets the paper's exact Acc/FID network.
* otherwise (the embedded presets): a classifier of the official architecture
  (:class:`wat.models.classifier.ActionClassifier`) is trained on the ground-truth training motions by
  :func:`train_classifier`, once per dataset fingerprint (hash of the data files and the classifier
  settings), and cached under ``<output_dir>/classifiers/``; every run of that dataset shares it. Its
  GT statistics are computed from the GT train / test motions with it, and its own accuracy is reported.

Either way ``EvalClassifier.info["sha256"]`` is the evaluator's identity (:func:`evaluator_sha256`), which every
run records (tag ``evaluator_sha256``): a run scored by another evaluator is not reused.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torch.nn import functional as F
from tqdm import tqdm

from wat.data.dataset import MotionDataset
from wat.errors import DataError
from wat.files import atomic_write, exclusive, file_sha256
from wat.metrics import accuracy, feature_statistics
from wat.models.classifier import ActionClassifier, classify, load_gt_statistics
from wat.readers import read_torch
from wat.rng import derive_seed, torch_global_seed, torch_threads
from wat.train import adam_with_schedule, check_finite

log = logging.getLogger(__name__)

BatchSampler = Callable[[np.random.Generator], tuple[Tensor, Tensor, Tensor]]
"""``rng -> (motion (B, T, D), stop (B,) int64, label (B,) int64)``: one training batch of the classifier."""

CLASSIFIER_THREADS = 1
"""torch threads a classifier this project trains is trained and its GT features computed on, whatever the
process's count. Training is seeded, but its float sums depend on the thread count and 100 epochs amplify
the last-bit differences into a different network (docs/evaluation.md); every Acc and FID is measured with
it, so it must not depend on the cores of the job that happened to train it first. On one thread the same
torch build gives the same classifier on any machine of the same instruction set."""


@dataclass
class EvalClassifier:
    """The classifier and the GT feature statistics FID compares against.

    Attributes:
        model: the classifier (eval mode).
        gt: ``{"train": (mu, sigma), "test": (mu, sigma)}`` in the configured FID mode.
        centered: FID mode: False = the official non-centred second moment ("paper"), True = covariance.
        info: provenance (``source``), the evaluator's identity (``sha256``: :func:`evaluator_sha256`) and, for
            a classifier this project trains, its own accuracy (``train_accuracy``, ``test_accuracy``).
    """

    model: ActionClassifier
    gt: dict[str, tuple[np.ndarray, np.ndarray]]
    centered: bool
    info: dict[str, Any]

    def accuracies(self) -> dict[str, float]:
        """The trained classifier's own accuracies on the GT splits as run metrics (``classifier_{test,train}_acc``);
        none for the official one."""
        return {f"classifier_{s}_acc": float(self.info[f"{s}_accuracy"]) for s in ("test", "train")
                if f"{s}_accuracy" in self.info}


def gt_motions(dataset: MotionDataset, max_len: int) -> tuple[Tensor, Tensor, Tensor]:
    """Every GT sequence padded to ``max_len`` (last pose repeated) ``(N, max_len, D)``, its last frame ``(N,)``
    and its label ``(N,)`` (:meth:`wat.data.dataset.MotionDataset.padded` as tensors)."""
    motion, end, label = dataset.padded(max_len)
    return torch.from_numpy(motion), torch.from_numpy(end), torch.from_numpy(label)


def gt_batches(dataset: MotionDataset, max_len: int, batch: int) -> BatchSampler:
    """Batches of ``batch`` GT motions drawn uniformly with replacement (the classifier's training data)."""
    motion, stop, label = gt_motions(dataset, max_len)

    def sample(rng: np.random.Generator) -> tuple[Tensor, Tensor, Tensor]:
        idx = torch.from_numpy(rng.integers(len(label), size=batch))
        return motion[idx], stop[idx], label[idx]

    return sample


def train_classifier(model: ActionClassifier, sample_batch: BatchSampler, *, epochs: int, epochs_fix: int,
                     steps_per_epoch: int, lr: float, seed: int, progress: bool) -> list[float]:
    """Train the classifier with cross-entropy (the trainer the official repository lacks).

    The optimizer and schedule are the WAT trainer's (:func:`wat.train.adam_with_schedule`: Adam, constant
    ``lr`` for ``epochs_fix`` epochs, then the official linear decay). Epoch ``e`` draws its batches from
    ``np.random.default_rng([seed, e])`` and runs with torch's global generator seeded from
    ``derive_seed(seed, e)`` (dropout), so a run is reproducible. Batches are cast to the model's dtype
    and device. The model is left in eval mode.

    Args:
        model: the classifier, trained in place.
        sample_batch: ``rng -> (motion (B, T, D), stop (B,) int64, label (B,) int64)``.
        epochs: number of epochs.
        epochs_fix: epochs at constant learning rate before the linear decay.
        steps_per_epoch: optimizer steps per epoch.
        lr: initial learning rate.
        seed: seed of every generator used.
        progress: show a tqdm bar (auto-disabled when not a terminal).

    Returns:
        Mean training loss of each epoch (``epochs`` floats).

    Raises:
        wat.train.NonFiniteLossError: the loss became NaN or Inf (names epoch and step).
    """
    if epochs < 1 or steps_per_epoch < 1 or not 0 <= epochs_fix <= epochs:
        raise ValueError(f"need epochs >= 1, steps_per_epoch >= 1, 0 <= epochs_fix <= epochs; got {epochs}, "
                         f"{steps_per_epoch}, {epochs_fix}")
    w = model.c_out.weight
    opt, sched = adam_with_schedule(model.parameters(), lr=lr, epochs=epochs, epochs_fix=epochs_fix)
    losses: list[float] = []
    model.train()
    bar = tqdm(range(epochs), desc="classifier", unit="epoch", disable=None if progress else True, dynamic_ncols=True)
    for epoch in bar:
        rng = np.random.default_rng([seed, epoch])
        total = 0.0
        with torch_global_seed(derive_seed(seed, epoch)):
            for step in range(steps_per_epoch):
                motion, stop, label = sample_batch(rng)
                logits = model(motion.to(device=w.device, dtype=w.dtype), stop.to(device=w.device))
                loss = F.cross_entropy(logits, label.to(device=w.device, dtype=torch.long))
                check_finite(loss, epoch, step)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                total += float(loss.detach())
        sched.step()
        losses.append(total / steps_per_epoch)
        bar.set_postfix(loss=f"{losses[-1]:.4g}")
    model.eval()
    return losses


CLASSIFIER_VERSION = 3
"""Part of the cache key: bump it whenever a code change alters the trained classifier, so that no
classifier trained by older code is reused from a cache (docs/convergence.md: the numbers that
changed between README versions). 3: trained on :data:`CLASSIFIER_THREADS` threads."""


def fingerprint(train: MotionDataset, test: MotionDataset, settings: Mapping[str, Any]) -> str:
    """Hash of both split files' bytes, the classifier settings and :data:`CLASSIFIER_VERSION`."""
    h = hashlib.sha256(json.dumps({**dict(settings), "code_version": CLASSIFIER_VERSION}, sort_keys=True,
                                  default=str).encode())
    for p in (train.path, test.path):
        h.update(p.read_bytes())
    return h.hexdigest()[:12]


def _arrays_sha256(arrays: Mapping[str, Any]) -> str:
    """SHA-256 of named arrays or tensors: each name, dtype, shape and bytes, in name order.

    Of the values, not of a file: ``torch.save`` writes the (temporary) file's name into its archive, so two
    identical classifiers cached by two processes differ in their bytes.
    """
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = arrays[name]
        a = np.ascontiguousarray(a.detach().cpu().numpy() if isinstance(a, Tensor) else np.asarray(a))
        h.update(json.dumps([name, str(a.dtype), list(a.shape)]).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def evaluator_sha256(parts: Mapping[str, Any]) -> str:
    """The evaluator's identity: SHA-256 of ``parts`` (digests and settings) as sorted JSON.

    The official classifier: ``{kind: official, centered, checkpoint, train, test}`` (the SHA-256 of its
    checkpoint and of both GT statistics files); a trained one: ``{kind: trained, centered, weights, gt}``
    (of its weights and of the GT statistics arrays FID compares against, :func:`_arrays_sha256`).
    """
    return hashlib.sha256(json.dumps(dict(parts), sort_keys=True).encode()).hexdigest()


def _gt_features(model: ActionClassifier, dataset: MotionDataset, max_len: int) -> tuple[Tensor, float]:
    """Features ``(N, F)`` of every GT motion of ``dataset`` and the classifier's accuracy on them (%)."""
    motion, stop, label = gt_motions(dataset, max_len)
    feats, logits = classify(model, motion.to(next(model.parameters()).dtype), stop, 256)
    return feats, 100.0 * accuracy(logits, label)


OFFICIAL_REPO = "https://github.com/wei-mao-2019/WAT"
"""The official repository, whose clone ``paths.official_dir`` names (``WAT_OFFICIAL_DIR``)."""


def official_files(data_cfg: Mapping[str, Any]) -> dict[str, Path] | None:
    """The authors' classifier checkpoint and GT statistics named by ``dataset.official_classifier``.

    ``official_classifier`` is ``{dir, epoch}``: a folder ``results/<dataset>_act_classifier`` of a clone
    of the official repository (``paths.official_dir``) and the epoch of its files, read in the
    repository's own layout: ``<dir>/models/vae_<epoch:04d>.p`` and
    ``<dir>/results/epo<epoch>_seed0_{train,test}.npz``. None when the dataset has no official
    classifier (ours is trained and cached instead). Checked before a run trains.

    Returns:
        ``{"checkpoint": ..., "train": ..., "test": ...}`` (the GT statistics of each split).

    Raises:
        DataError: the folder or one of its files is missing (one line naming it, the setting and what to clone).
    """
    node = data_cfg.get("official_classifier")
    if not node:
        return None
    if not isinstance(node, Mapping) or set(node) != {"dir", "epoch"} or not isinstance(node["epoch"], int):
        raise DataError(f"dataset.official_classifier must be {{dir: <folder>, epoch: <int>}} or null, got {node!r}")
    folder, epoch = Path(str(node["dir"])).expanduser().resolve(), int(node["epoch"])
    clone = folder.parent.parent
    if not folder.is_dir():
        raise DataError(f"{folder}: not found; paths.official_dir (WAT_OFFICIAL_DIR) must name a clone of "
                        f"{OFFICIAL_REPO} (git clone {OFFICIAL_REPO} {clone}), which has results/{folder.name}")
    files = {"checkpoint": folder / "models" / f"vae_{epoch:04d}.p",
             **{split: folder / "results" / f"epo{epoch}_seed0_{split}.npz" for split in ("train", "test")}}
    for path in files.values():
        if not path.is_file():
            raise DataError(f"{path}: missing from the clone of the official repository at {clone}; it is "
                            f"{path.relative_to(clone)} in {OFFICIAL_REPO} (restore it: git -C {clone} checkout .)")
    return files


def _load_official(files: Mapping[str, Path], centered: bool) -> EvalClassifier:
    """The authors' classifier and GT statistics (:func:`official_files`)."""
    model = ActionClassifier.from_wat_checkpoint(files["checkpoint"])
    gt = {}
    for split in ("train", "test"):
        g = load_gt_statistics(files[split])
        gt[split] = (g["mu"], g["cov"]) if not centered else feature_statistics(g["feats"], centered=True)
    sha = evaluator_sha256({"kind": "official", "centered": centered, **{k: file_sha256(p) for k, p in files.items()}})
    return EvalClassifier(model, gt, centered, {"source": str(files["checkpoint"]), "sha256": sha})


def load_eval_classifier(data_cfg: Mapping[str, Any], train: MotionDataset, test: MotionDataset, output_dir: str,
                         centered: bool, tracker: Any, device: torch.device | str = "cpu",
                         share: Any = None) -> EvalClassifier:
    """The classifier and GT statistics for this dataset (see the module docstring), the classifier on ``device``.

    A classifier this project trains is trained and its GT statistics computed on the CPU (once per
    dataset; cached), then moved; the evaluation runs it on ``device``.

    Args:
        data_cfg: the resolved ``dataset`` config node (``classifier`` settings, ``official_classifier``).
        train: the training split (the classifier's training data and the ``FID_tr`` reference).
        test: the test split (the ``FID_te`` reference).
        output_dir: where trained classifiers are cached (``paths.output_dir``).
        centered: FID mode (see :class:`EvalClassifier`).
        tracker: receives the classifier's own accuracies (:meth:`EvalClassifier.accuracies`).
        device: where the returned classifier's model is.
        share: a :class:`wat.tracking.FileShare` (None: none): a classifier missing here is fetched from
            the store if another machine trained it (key ``classifier/<dataset>-<fingerprint>``), and one
            trained here is put there.
    """
    out = _load_eval_classifier(data_cfg, train, test, output_dir, centered, share)
    tracker.log_metrics(out.accuracies())
    out.model.to(device)
    return out


def _load_eval_classifier(data_cfg: Mapping[str, Any], train: MotionDataset, test: MotionDataset, output_dir: str,
                          centered: bool, share: Any) -> EvalClassifier:
    official = official_files(data_cfg)
    if official is not None:
        return _load_official(official, centered)
    settings = data_cfg["classifier"]
    max_len = int(data_cfg["max_len"])
    fp = fingerprint(train, test, settings)
    folder = Path(output_dir) / "classifiers" / f"{data_cfg['name']}-{fp}"
    ck = folder / "classifier.pt"
    with torch_global_seed(int(settings["seed"])):  # the initialisation of a classifier trained below
        model = ActionClassifier(n_features=train.n_features, n_action=len(train.actions),
                                 nh_rnn=int(settings["nh_rnn"]), nh_mlp=list(settings["nh_mlp"]),
                                 use_bn=bool(settings["use_bn"]), dropout=float(settings["dropout"]))
    feats: dict[str, Tensor] = {}
    key = f"classifier/{folder.name}"
    with exclusive(folder.parent / f".{folder.name}.lock"):  # parallel jobs train it once; the others wait
        if not ck.exists() and share is not None and share.fetch(key, folder):
            log.info("classifier %s: fetched from the store (trained on another machine)", key)
        if ck.exists():
            state = read_torch(ck)
            model.load_state_dict(state["model"])
            model.eval()
            info = state["info"]
            log.info("classifier %s (cached; its test accuracy %.1f %%)", ck, info["test_accuracy"])
        else:
            folder.mkdir(parents=True, exist_ok=True)
            log.info("training the evaluation classifier for %s (cached afterwards in %s)", data_cfg["name"], folder)
            with torch_threads(CLASSIFIER_THREADS):
                losses = train_classifier(model, gt_batches(train, max_len, int(settings["batch_size"])),
                                          epochs=int(settings["epochs"]), epochs_fix=int(settings["epochs_fix"]),
                                          steps_per_epoch=int(settings["steps_per_epoch"]), lr=float(settings["lr"]),
                                          seed=int(settings["seed"]), progress=False)
                acc = {}
                for split, d in (("train", train), ("test", test)):
                    feats[split], acc[split] = _gt_features(model, d, max_len)
            info = {"dataset": data_cfg["name"], "fingerprint": fp, "final_loss": losses[-1],
                    "train_accuracy": acc["train"], "test_accuracy": acc["test"]}
            atomic_write(ck, partial(torch.save, {"model": model.state_dict(), "info": info,
                                                  "settings": dict(settings)}))
            atomic_write(folder / "info.json", lambda f: f.write_text(json.dumps(info, indent=1)))
            if share is not None:
                share.put(key, [ck, folder / "info.json"])
            log.info("classifier trained: train acc %.1f %%, test acc %.1f %%", info["train_accuracy"],
                     info["test_accuracy"])
    gt = {}
    with torch_threads(CLASSIFIER_THREADS):  # the same GT statistics as the run that trained it
        for split, d in (("train", train), ("test", test)):
            f = feats[split] if split in feats else _gt_features(model, d, max_len)[0]
            gt[split] = feature_statistics(f, centered=centered)
    stats = {f"{split}_{i}": a for split, pair in gt.items() for i, a in enumerate(pair)}  # (mu, sigma) per split
    sha = evaluator_sha256({"kind": "trained", "centered": centered, "weights": _arrays_sha256(model.state_dict()),
                            "gt": _arrays_sha256(stats)})
    return EvalClassifier(model, gt, centered, {"source": str(ck), **info, "sha256": sha})


def with_reference(classifier: EvalClassifier, dataset: MotionDataset, max_len: int) -> EvalClassifier:
    """The same classifier with ``dataset``'s GT statistics as the ``test`` reference of FID.

    For evaluating on the validation split: its ``fid_te`` is then the distance to the validation
    motions, and nothing of the test split is read.
    """
    feats, acc = _gt_features(classifier.model, dataset, max_len)
    gt = {**classifier.gt, "test": feature_statistics(feats, centered=classifier.centered)}
    return EvalClassifier(classifier.model, gt, classifier.centered,
                          {**classifier.info, "reference": f"{dataset.split} ({acc:.1f} % GT accuracy)"})
