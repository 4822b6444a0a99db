"""No file the suite reads can run code: malicious checkpoints, official-format pickles and .npz files are
refused with one line naming the file and the refused global; every real official file and every file the
project writes still loads, with identical contents; no unrestricted loader is called anywhere else."""

from __future__ import annotations

import os
import pickle
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import official_clone, write_official

from wat.errors import DataError
from wat.readers import read_npz, read_official_pickle, read_torch

REPO = Path(__file__).resolve().parents[1]


class Payload:
    """Unpickling this would create ``marker`` (what a malicious file would do instead)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple:
        return (os.system, (f"touch {self.marker}",))


def _malicious(tmp: Path) -> dict[str, tuple[Path, object]]:
    marker = tmp / "pwned"
    evil = Payload(marker)
    pt = tmp / "last.pt"
    torch.save({"model": {"w": torch.zeros(2)}, "meta": {"x": evil}}, pt)
    p = tmp / "vae_0500.p"
    with p.open("wb") as f:
        pickle.dump({"model_dict": {"w": torch.zeros(2)}, "meta": evil}, f)
    npz = tmp / "data_train.npz"
    np.savez(npz, data=np.array({"walk": [np.zeros((3, 2))], "x": evil}, dtype=object))
    return {"pt": (pt, read_torch), "p": (p, read_official_pickle), "npz": (npz, read_npz)}


@pytest.mark.parametrize("kind", ["pt", "p", "npz"])
def test_a_malicious_file_is_refused_and_runs_nothing(tmp_path: Path, kind: str) -> None:
    path, reader = _malicious(tmp_path)[kind]
    with pytest.raises(DataError) as err:
        reader(path)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(str(path)) and "refused to unpickle" in msg
    assert re.search(r"(posix|os|nt)\.system", msg), msg  # the refused global is named
    assert not (tmp_path / "pwned").exists()


def test_the_unrestricted_loaders_would_have_run_it(tmp_path: Path) -> None:
    """The payload is real: plain ``pickle`` runs it (so the refusals above are not vacuous)."""
    path, _ = _malicious(tmp_path)["p"]
    with path.open("rb") as f:
        pickle.Unpickler(f).load()
    assert (tmp_path / "pwned").exists()


def test_every_official_file_loads_identically() -> None:
    clone = official_clone()
    files = sorted(clone.rglob("*.p")) + sorted(clone.rglob("*.npz"))
    if not files:
        pytest.skip(f"no clone of the official repository at {clone}")
    for path in files:
        with path.open("rb") as f:
            ref = pickle.Unpickler(f).load() if path.suffix == ".p" else None  # trusted fixture: compare
        if path.suffix == ".p":
            got = read_official_pickle(path)
            assert list(got["model_dict"]) == list(ref["model_dict"]) and got["meta"] == ref["meta"], path
            for k, v in ref["model_dict"].items():
                assert torch.equal(got["model_dict"][k], v) and got["model_dict"][k].dtype == v.dtype, (path, k)
        else:
            with np.load(path, allow_pickle=True) as z:  # trusted fixture: the reference reading
                want = {k: z[k] for k in z.files}
            got = read_npz(path)
            assert set(got) == set(want), path
            for k in want:
                _assert_same(got[k].item() if got[k].dtype == object else got[k],
                             want[k].item() if want[k].dtype == object else want[k], f"{path}:{k}")


def _assert_same(a: object, b: object, where: str) -> None:
    assert type(a) is type(b), where
    if isinstance(a, dict):
        assert list(a) == list(b), where
        for k in a:
            _assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and np.array_equal(a, b), where
    else:
        assert a == b or (a != a and b != b), where


def test_files_the_project_writes_load(tmp_path: Path) -> None:
    """An official-layout dataset file (both variants), a torch.save checkpoint and a legacy torch file."""
    data = {"a": [np.arange(12.0).reshape(4, 3)], "b": [{"poses": np.ones((5, 3), np.float32)}]}
    cand = {"a_0": {"a": np.array([0]), "b": np.array([0])}}
    write_official(tmp_path / "d.npz", data, cand)
    got = read_npz(tmp_path / "d.npz")
    _assert_same(got["data"].item(), data, "data")
    _assert_same(got["data_cand"].item(), cand, "data_cand")
    ck = {"model": {"w": torch.randn(3, dtype=torch.float64)}, "meta": {"config": {"a": [1, 2.5, None, "x"]}},
          "history": [{"epoch": 0, "train_loss": 1.5}], "epoch": 1}
    torch.save(ck, tmp_path / "last.pt")
    back = read_torch(tmp_path / "last.pt")
    assert back["meta"] == ck["meta"] and back["history"] == ck["history"] and torch.equal(back["model"]["w"],
                                                                                           ck["model"]["w"])
    torch.save(ck, tmp_path / "legacy.pt", _use_new_zipfile_serialization=False)
    assert not zipfile.is_zipfile(tmp_path / "legacy.pt")
    assert torch.equal(read_torch(tmp_path / "legacy.pt")["model"]["w"], ck["model"]["w"])


@pytest.mark.parametrize("reader", [read_torch, read_official_pickle, read_npz])
def test_a_damaged_file_is_one_line(tmp_path: Path, reader: object) -> None:
    bad = tmp_path / "bad.bin"
    bad.write_bytes(b"\x80\x04garbage")
    with pytest.raises(DataError) as err:
        reader(bad)
    assert str(err.value).startswith(str(bad)) and "\n" not in str(err.value)


def test_no_unrestricted_loader_outside_wat_readers() -> None:
    """``pickle.load``, ``torch.load(weights_only=False)`` and ``np.load(allow_pickle=True)`` appear only in
    ``wat/readers.py`` (and, spelled out for trusted references, in this test file)."""
    patterns = re.compile(r"pickle\.load\(|" + "weights_only" + r"\s*=\s*False|" + "allow_pickle" + r"\s*=\s*True|"
                          + r"pickle\.Unpickler\(")
    offenders = []
    for path in sorted(REPO.rglob("*.py")):
        rel = path.relative_to(REPO)
        if rel.parts[0].startswith(".") or rel in (Path("wat/readers.py"), Path("tests/test_readers.py")):
            continue
        for i, line in enumerate(path.read_text().splitlines(), 1):
            if patterns.search(line):
                offenders.append(f"{rel}:{i}: {line.strip()}")
    assert not offenders, offenders
