"""Reading and writing files safely: atomic writes, checked ``.npz`` reads, output checks.

Every command that writes results checks its outputs *before* doing any work, and every
file is written to a temporary name in the same folder and renamed over the target, so a
crash or a full disk never leaves a half-written file in place of a good one.
"""

from __future__ import annotations

import os
import stat
import tempfile
import zipfile
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

import numpy as np

from sim.errors import DataFileError, OutputPathError


def _umask() -> int:
    """The process's umask, read without changing it where Linux tells it (os.umask sets
    it to read it, which another thread creating a file at that moment would see)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextmanager
def atomic_open(path: str | Path, mode: str = "w", **kw) -> Iterator[IO]:
    """Open a temporary file next to ``path``; on a clean exit it is fsynced and renamed
    over ``path``, on an exception it is removed and ``path`` is left untouched."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        # mkstemp makes the file private (0600); a written result gets the mode any new
        # file gets (0666 less the umask), or keeps the mode of the file it replaces
        mask = _umask()
        mode_bits = stat.S_IMODE(path.stat().st_mode) if path.exists() else 0o666 & ~mask
        os.chmod(tmp, mode_bits)
        with os.fdopen(fd, mode, **kw) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_open`)."""
    with atomic_open(path, "wb") as f:
        f.write(data)


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically (see :func:`atomic_open`)."""
    atomic_write_bytes(path, text.encode())


def load_npz(path: str | Path, required: Iterable[str] = ()) -> dict[str, np.ndarray]:
    """All arrays of an ``.npz`` file, read eagerly.

    Raises :class:`DataFileError` naming the file when it is missing, truncated, not an
    npz archive, holds pickled objects, or lacks one of the ``required`` arrays.
    """
    path = Path(path)
    if not path.is_file():
        raise DataFileError(f"{path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as z:
            if not isinstance(z, np.lib.npyio.NpzFile):
                raise DataFileError(f"{path}: a single .npy array, not an .npz archive")
            arrays = {k: z[k] for k in z.files}
    except DataFileError:
        raise
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as e:
        # numpy reports a truncated or non-npz file as "pickled data" or a zip error
        raise DataFileError(
            f"{path}: unreadable .npz (truncated or corrupt: {type(e).__name__}); "
            "regenerate or replace the file"
        ) from None
    missing = [k for k in required if k not in arrays]
    if missing:
        raise DataFileError(
            f"{path}: missing array(s) {', '.join(missing)} (has {', '.join(arrays) or 'none'})"
        )
    return arrays


def _existing_ancestor(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_output_dir(path: str | Path, option: str = "--out") -> Path:
    """Check that ``path`` is, or can be made, a writable folder; nothing is created.

    Raises :class:`OutputPathError` naming ``option`` when ``path`` (or a parent) is a file
    or the folder is not writable.
    """
    path = Path(path)
    anc = _existing_ancestor(path)
    if not anc.is_dir():
        raise OutputPathError(f"{option} {path}: {anc} is a file, not a folder; give a folder path")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise OutputPathError(
            f"{option} {path}: {anc} is not writable; choose a folder you can write to"
        )
    return path


def check_output_file(path: str | Path, option: str, overwrite: bool = False) -> Path:
    """Check that a new file can be written at ``path`` before any work is done.

    An existing file is refused unless ``overwrite`` (results are never replaced
    silently); a folder at ``path`` or an unwritable parent is refused too.
    """
    path = Path(path)
    if path.is_dir():
        raise OutputPathError(f"{option} {path}: is a folder; give a file name")
    if path.exists() and not overwrite:
        raise OutputPathError(
            f"{option} {path}: the file exists; pass --overwrite to replace it, "
            "or choose another name"
        )
    check_output_dir(path.parent, option)
    return path


def json_default(o):
    """``json.dumps(..., default=json_default)``: numpy arrays and scalars as lists and
    numbers, paths as strings."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"{type(o).__name__} is not JSON-serialisable")
