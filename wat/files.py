"""Writing files whole or not at all: a reader (or a resumed run) never sees a half-written file."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path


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
