"""Resumable run state: written atomically, checked on load.

A checkpoint is a pickle of plain Python / NumPy objects (no JAX arrays, no classes of
ours), with a format tag and a SHA-256 of the payload, so a truncated or corrupted file
is detected and reported instead of being half-loaded.
"""

from __future__ import annotations

import hashlib
import pickle
from pathlib import Path
from typing import Any

import jax
import numpy as np

from wmrjax.io.atomic import atomic_write_bytes

__all__ = ["load_checkpoint", "save_checkpoint", "to_numpy"]

MAGIC = b"WMRJAX-CKPT-1\n"


def to_numpy(tree: Any) -> Any:
    """JAX arrays -> NumPy arrays, everywhere in nested dicts/lists/tuples and pytrees.

    Plain containers are walked by hand, not with ``tree_map``: that would sort dict keys
    and so change, e.g., the column order of a history restored from a checkpoint.
    """
    if isinstance(tree, dict):
        return {k: to_numpy(v) for k, v in tree.items()}
    if isinstance(tree, list):
        return [to_numpy(v) for v in tree]
    if type(tree) is tuple:
        return tuple(to_numpy(v) for v in tree)
    if isinstance(tree, jax.Array):
        return np.asarray(tree)
    if hasattr(tree, "__dataclass_fields__") or type(tree).__module__.startswith("optax"):
        return jax.tree_util.tree_map(lambda x: np.asarray(x) if hasattr(x, "shape") else x,
                                      tree)
    return tree


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> None:
    payload = pickle.dumps(to_numpy(state), protocol=pickle.HIGHEST_PROTOCOL)
    digest = hashlib.sha256(payload).hexdigest().encode()
    atomic_write_bytes(path, MAGIC + digest + b"\n" + payload)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load and verify; ``ValueError`` naming the file if it is not a good checkpoint."""
    try:
        raw = Path(path).read_bytes()
    except OSError as err:
        raise ValueError(f"checkpoint {str(path)!r}: cannot read it ({err.strerror})") from None
    if not raw.startswith(MAGIC):
        raise ValueError(f"checkpoint {str(path)!r} is not a wmrjax checkpoint (bad header)")
    rest = raw[len(MAGIC):]
    digest, _, payload = rest.partition(b"\n")
    if hashlib.sha256(payload).hexdigest().encode() != digest:
        raise ValueError(f"checkpoint {str(path)!r} is truncated or corrupted (checksum "
                         "mismatch); the other files in its directory are untouched")
    return pickle.loads(payload)
