"""Atomic file writes: a result is either the old file or the complete new one, never a
half-written mix (temporary file in the same directory, fsync, rename, fsync the dir)."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

__all__ = ["atomic_write_bytes", "atomic_write_json", "atomic_write_text", "prepare_out_dir"]


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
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


def prepare_out_dir(path: str | os.PathLike[str], *, overwrite: bool, resume: bool = False,
                    marker: str | None = None, create: bool = True) -> Path:
    """Create an output directory, refusing to reuse a non-empty one.

    A non-empty directory is an error unless ``overwrite`` (files in it get replaced) or
    ``resume`` (the caller continues its own run there; ``marker`` names a file that must
    exist for that). ``create=False`` only checks (for the processes of a multi-process
    run that do not write, and to check before starting JAX).
    """
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {str(out)!r} exists and is not a directory")
    non_empty = out.is_dir() and any(out.iterdir())
    if resume:
        if marker is not None and not (out / marker).exists():
            raise ValueError(f"--resume: {str(out / marker)!r} does not exist; nothing to resume")
    elif non_empty and not overwrite:
        raise ValueError(
            f"--out {str(out)!r} is not empty; pass --overwrite to replace its files, or "
            "--resume to continue the run saved there"
        )
    if create:
        out.mkdir(parents=True, exist_ok=True)
    return out
