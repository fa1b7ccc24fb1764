"""Reading ``.npz`` files of a run folder (checkpoints, ``policy.npz``) with damage reported in one line."""

from __future__ import annotations

import zipfile
import zlib
from pathlib import Path

import numpy as np

#: What np.load and reading the members of a truncated or corrupt .npz raise.
NPZ_ERRORS = (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, zlib.error)


class DamagedFileError(ValueError):
    """A file of a run folder that cannot be read back (truncated or corrupt)."""


def read_npz(path: str | Path, what: str = "file") -> dict[str, np.ndarray]:
    """Every array of the ``.npz`` at ``path`` (each member read whole, so its CRC is checked).

    Raises :class:`DamagedFileError` (a ValueError) in one line naming ``what`` and the file;
    a missing file stays FileNotFoundError.
    """
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise
    except NPZ_ERRORS as exc:
        detail = " ".join(f"{type(exc).__name__}: {exc}".split())
        raise DamagedFileError(f"{what} {path} is damaged (truncated or corrupt; {detail})") from None
