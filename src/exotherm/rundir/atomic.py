"""File I/O of run folders: atomic writes (a temporary file next to the target, fsync, then
``os.replace``, with the umask's mode), whole-file checked ``.npz`` reads, writable-folder checks."""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

#: What np.load and reading the members of a truncated or corrupt .npz raise.
NPZ_ERRORS = (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, zlib.error)


class DamagedFileError(ValueError):
    """A file of a run folder that cannot be read back (truncated or corrupt)."""


def read_npz(path: str | Path, what: str = "file") -> dict[str, np.ndarray]:
    """Every array of the ``.npz`` at ``path`` (each member read whole, so its CRC is checked).

    Raises :class:`DamagedFileError` (a ValueError) in one line naming ``what`` and the file.
    """
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise
    except NPZ_ERRORS as exc:
        detail = " ".join(f"{type(exc).__name__}: {exc}".split())
        raise DamagedFileError(f"{what} {path} is damaged (truncated or corrupt; {detail})") from None


def file_mode() -> int:
    """The mode a plain ``open(path, "w")`` would give a new file: 0o666 minus the umask.

    Every file exotherm writes gets it (``tempfile.mkstemp`` alone gives 0o600), so that
    training, evaluation and report files share one umask-respecting policy.
    """
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def check_writable_dir(path: str | os.PathLike, what: str = "--out") -> Path:
    """Check, before any work, that ``path`` is (or can become) a folder we can write into.

    Creates nothing (a probe file in the nearest existing ancestor is made and removed);
    raises ValueError in one line naming ``what`` and the path.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{what} {p} is a file, not a folder")
    a = p
    while not a.exists() and a != a.parent:
        a = a.parent
    if not a.is_dir():
        raise ValueError(f"{what} {p}: {a} is a file, not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".exotherm-write-probe.", dir=a)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ValueError(f"{what} {p} is not writable ({exc.strerror or exc} in {a})") from None
    return p


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically, readable by all as a plain file would be (the umask)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, file_mode())  # mkstemp makes it 0600
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")
