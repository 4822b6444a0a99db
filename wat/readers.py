"""Reading files without running code: every checkpoint, dataset and statistics file goes through here.

Python's pickle runs whatever a file tells it to, and checkpoints, the official ``.npz`` files and
their statistics are pickles inside. Researchers download these files from drives and forks, so no
reader trusts them:

* **torch checkpoints** (ours, ``torch.save``): ``torch.load(..., weights_only=True)``: tensors,
  numbers, strings, lists, tuples and dicts only (:func:`read_torch`);
* **the official plain-pickle ``.p`` files** (classifiers, WAT checkpoints: ``pickle.dump`` of
  ``{"model_dict": OrderedDict of tensors, "meta": {...}}``): a restricted unpickler that allows
  ``collections.OrderedDict``, torch's tensor rebuild function and its storage loader (whose bytes
  are read with ``weights_only=True`` again) and nothing else (:func:`read_official_pickle`);
* **``.npz`` files** (the official datasets and GT statistics, whose dicts are pickled object
  arrays, and the files this project writes): every member is read with numpy's own header reader;
  an object array is unpickled with a restricted unpickler that allows numpy arrays, dtypes and
  scalars (and the plain containers pickle builds without any global), nothing else (:func:`read_npz`).

Anything else is refused with one line naming the file and the refused global (:class:`DataError`):
nothing a user downloads can run code here.
"""

from __future__ import annotations

import functools
import io
import pickle
import re
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from wat.errors import DataError


def _refused(path: Path, module: str, name: str, allowed: str) -> DataError:
    return DataError(f"{path}: refused to unpickle {module}.{name} (a file that names it could run code when "
                     f"loaded; only {allowed} are allowed): not a file of this format, do not use it")


class _Restricted(pickle.Unpickler):
    """An unpickler that resolves only the ``allowed`` globals (``(module, name) -> object``)."""

    def __init__(self, stream: Any, path: Path, allowed: dict[tuple[str, str], Any], what: str) -> None:
        super().__init__(stream)
        self._path, self._allowed, self._what = path, allowed, what

    def find_class(self, module: str, name: str) -> Any:  # noqa: D102
        if (module, name) in self._allowed:
            return self._allowed[(module, name)]
        raise _refused(self._path, module, name, self._what)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0][:200] if text else type(exc).__name__


def read_torch(path: str | Path, *, mmap: bool = False) -> Any:
    """A ``torch.save`` file, with ``weights_only=True`` (tensors and plain containers only).

    Raises:
        DataError: a missing, truncated or corrupt file, or one that names anything else (the refused
            global is named).
    """
    import torch

    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: no such file")
    with path.open("rb") as f:
        legacy = f.read(1) == b"\x80"  # a pre-1.6 torch.save file is a bare pickle stream
    if not zipfile.is_zipfile(path) and not legacy:  # a truncated or corrupt file fails here
        raise DataError(f"{path}: not a readable checkpoint (not a torch.save file: truncated or corrupt?)")
    try:
        return torch.load(path, map_location="cpu", weights_only=True, mmap=mmap)
    except pickle.UnpicklingError as exc:  # weights_only refused a global: name it
        found = re.search(r"(?:unsupported GLOBAL|Unsupported global: GLOBAL) ([\w.]+)", str(exc), re.IGNORECASE)
        name = found.group(1) if found else _first_line(exc)
        raise DataError(f"{path}: refused to unpickle {name} (a file that names it could run code when loaded; "
                        "only tensors, numbers, strings, lists and dicts are allowed): do not use it") from None
    except Exception as exc:  # torch raises RuntimeError, EOFError, ... for a damaged file
        raise DataError(f"{path}: not a readable checkpoint ({_first_line(exc)})") from None


def read_official_pickle(path: str | Path) -> Any:
    """An official ``.p`` file (``pickle.dump`` of a dict of tensors), unpickled with a restricted unpickler.

    Raises:
        DataError: a missing or unreadable file, or one naming a global other than ``OrderedDict`` and
            torch's tensor rebuilding (the refused global is named).
    """
    import collections

    import torch
    from torch._utils import _rebuild_tensor_v2

    path = Path(path)

    def storage_from_bytes(b: bytes) -> Any:  # torch.storage._load_from_bytes, without its weights_only=False
        return torch.load(io.BytesIO(b), map_location="cpu", weights_only=True)

    allowed: dict[tuple[str, str], Any] = {("collections", "OrderedDict"): collections.OrderedDict,
                                           ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor_v2,
                                           ("torch.storage", "_load_from_bytes"): storage_from_bytes}
    try:
        with path.open("rb") as f:
            return _Restricted(f, path, allowed, "tensors, OrderedDict and plain containers").load()
    except DataError:
        raise
    except Exception as exc:  # truncated file, bad opcode, a refused inner storage, ...
        raise DataError(f"{path}: not a readable checkpoint ({_first_line(exc)})") from None


@functools.cache
def _numpy_globals() -> dict[tuple[str, str], Any]:
    """What an object array of dicts, lists, arrays and scalars needs, under numpy 1's and numpy 2's module paths
    (built once per process)."""
    import codecs
    import importlib

    try:
        multiarray = importlib.import_module("numpy._core.multiarray")  # numpy >= 2
    except ImportError:  # pragma: no cover - numpy 1
        multiarray = importlib.import_module("numpy.core.multiarray")
    table: dict[tuple[str, str], Callable[..., Any] | type] = {
        ("numpy", "ndarray"): np.ndarray, ("numpy", "dtype"): np.dtype,
        ("_codecs", "encode"): codecs.encode}  # how protocol-2 pickles spell bytes: codecs.encode(str, "latin1")
    for mod in ("numpy.core.multiarray", "numpy._core.multiarray"):
        table[(mod, "_reconstruct")] = multiarray._reconstruct
        table[(mod, "scalar")] = multiarray.scalar
    return table


def read_npz(path: str | Path) -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` file, object arrays unpickled with a restricted unpickler.

    Returns:
        member name (without ``.npy``) -> array, as ``np.load`` returns them (an object array of shape
        ``()`` holds the official files' dicts: ``.item()``).

    Raises:
        DataError: a missing or unreadable file, or an object array naming a global other than numpy's
            array, dtype and scalar reconstruction (the refused global is named).
    """
    path = Path(path)
    out: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(path) as z:
            for member in z.namelist():
                if not member.endswith(".npy"):
                    continue
                with z.open(member) as f:
                    raw = io.BytesIO(f.read())
                fmt = np.lib.format
                version = fmt.read_magic(raw)
                _, _, dtype = (fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0)(raw)
                if dtype.hasobject:  # numpy writes an object array as a pickle after the header
                    value = _Restricted(raw, path, _numpy_globals(), "numpy arrays, dtypes, scalars and plain "
                                        "containers").load()
                    if not isinstance(value, np.ndarray):
                        raise DataError(f"{path}: member {member} is a pickled {type(value).__name__}, not an array")
                else:
                    raw.seek(0)
                    value = np.lib.format.read_array(raw, allow_pickle=False)
                out[member[: -len(".npy")]] = value
    except DataError:
        raise
    except Exception as exc:  # bad zip, bad header, truncated member, ...
        raise DataError(f"{path}: not a readable .npz file ({_first_line(exc)}); re-download or regenerate "
                        "it") from None
    return out
