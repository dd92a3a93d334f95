"""Atomic file writes: a result is either the old file or the complete new one, never a
half-written mix (temporary file in the same directory, fsync, rename, fsync the dir)."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

__all__ = ["atomic_write_bytes", "atomic_write_json", "atomic_write_text", "check_out_dir",
           "prepare_out_dir"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically, with the permissions a plain ``open`` would
    give (``0o666`` less the umask; the temporary file starts private)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fchmod(fh.fileno(), 0o666 & ~_umask())
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    try:  # make the rename itself durable
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:  # pragma: no cover - some file systems refuse directory fsync
        pass
    return path


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike[str], obj: Any) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False, allow_nan=False)
                             + "\n")


def check_out_dir(path: str | os.PathLike[str], *, overwrite: bool = False,
                  resume: bool = False, marker: str | None = None) -> Path:
    """Check an output directory without creating it (pure Python: call it before JAX
    starts). ``ValueError`` if ``path`` is a file, or a non-empty directory unless
    ``overwrite`` (its files get replaced) or ``resume`` (the caller continues its own run
    there; ``marker`` names a file that must exist for that)."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {str(out)!r} exists and is not a directory")
    non_empty = out.is_dir() and any(out.iterdir())
    if resume:
        if marker is not None and not (out / marker).exists():
            raise ValueError(f"--resume: {str(out / marker)!r} does not exist; nothing to resume")
    elif non_empty and not overwrite:
        raise ValueError(
            f"--out {str(out)!r} is not empty; pass --overwrite to replace its files"
            + (", or --resume to continue the run saved there" if marker else "")
        )
    return out


def prepare_out_dir(path: str | os.PathLike[str], *, overwrite: bool, resume: bool = False,
                    marker: str | None = None, create: bool = True) -> Path:
    """:func:`check_out_dir`, then create the directory (unless ``create=False``)."""
    out = check_out_dir(path, overwrite=overwrite, resume=resume, marker=marker)
    if create:
        out.mkdir(parents=True, exist_ok=True)
    return out
