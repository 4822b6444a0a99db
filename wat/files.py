"""Files shared by runs: written whole or not at all, and created once when several processes want them.

A reader (or a resumed run) never sees a half-written file (:func:`atomic_write`); work that creates a
shared file (the embedded dataset, a cached classifier, the MLflow schema) runs under an inter-process
lock (:func:`exclusive`), so parallel jobs on one machine do it once and the others wait and reuse it.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from filelock import FileLock


def atomic_write(path: str | Path, write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then rename it to ``path``.

    The temporary name keeps ``path``'s suffix (``np.savez`` appends ``.npz`` to names without it)
    and carries the process id, so two processes writing the same file never share a temporary file.
    A failing ``write`` leaves ``path`` as it was and removes the temporary file.

    Args:
        path: the destination.
        write: writes the whole content to the path it is given.

    Returns:
        ``path`` as a :class:`Path`.
    """
    path = Path(path)
    tmp = path.with_name(f"{path.stem}.tmp{os.getpid()}{path.suffix}")
    try:
        write(tmp)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


@contextmanager
def exclusive(lock_path: str | Path) -> Iterator[None]:
    """Hold an inter-process lock on ``lock_path`` (created with its folder if missing) for the block.

    A process that finds the lock taken waits until it is released. The lock is an OS file lock
    (``filelock``): it is released when its holder exits, even by a crash, so a killed job never
    blocks the others.

    Args:
        lock_path: the lock file (e.g. ``<folder>/.lock``); keep it beside what it protects.
    """
    lock_path = Path(lock_path)
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(str(lock_path)):
        yield


def file_sha256(path: str | Path) -> str:
    """The SHA-256 hex digest of a file's bytes (read in 1 MiB chunks)."""
    import hashlib

    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
