"""Resumable tuning state, as data only: JSON for the record, ``.npz`` arrays for the numbers.

A checkpoint is one ``.npz`` file (written atomically) holding

* ``__meta__``: UTF-8 JSON as a ``uint8`` array: ``{"format": "wmrjax-checkpoint/2",
  "state": {...}}``, the run's configuration, counters, history rows, held-out curve,
  normalisers and the black-box samplers' plain state (NumPy's bit-generator state);
* one array per entry of ``arrays``: the gains ``z/<name>``, the optimiser state's leaves
  ``opt/<i>`` (in ``jax.tree_util`` order of a freshly initialised optimiser state), and
  for CMA-ES every generation's candidates and costs (its state is rebuilt by replaying
  them from its seed).

It is read with ``numpy.load(..., allow_pickle=False)``: nothing in it can run code. Any
other file, a pickle (such as the ``checkpoint.pkl`` of earlier versions), an object
array, an unknown format or a truncated zip is refused with one ``ValueError`` line.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from wmrjax.io.atomic import atomic_write_bytes

__all__ = ["CHECKPOINT", "FORMAT", "LEGACY", "load_checkpoint", "save_checkpoint"]

FORMAT = "wmrjax-checkpoint/2"
#: File name of a run folder's checkpoint.
CHECKPOINT = "checkpoint.npz"
#: The pickled checkpoint of earlier versions: refused, never loaded.
LEGACY = "checkpoint.pkl"
_META = "__meta__"


def save_checkpoint(path: str | Path, state: dict[str, Any],
                    arrays: dict[str, Any]) -> None:
    """Write ``state`` (JSON-able) and ``arrays`` (name -> numeric array) atomically."""
    meta = json.dumps({"format": FORMAT, "state": state}, allow_nan=True).encode("utf-8")
    payload: dict[str, np.ndarray] = {_META: np.frombuffer(meta, dtype=np.uint8)}
    for name, value in arrays.items():
        arr = np.asarray(value)
        if arr.dtype == object:
            raise TypeError(f"checkpoint array {name!r} is an object array; only numbers")
        payload[name] = arr
    buf = io.BytesIO()
    np.savez(buf, **payload)  # type: ignore[arg-type]  # numpy stubs: allow_pickle
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: str | Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """``(state, arrays)`` of a checkpoint; ``ValueError`` (one line naming the file) if it
    is not one, without executing anything from it."""
    where = f"checkpoint {str(path)!r}"
    try:
        raw = Path(path).read_bytes()
    except OSError as err:
        raise ValueError(f"{where}: cannot read it ({err.strerror})") from None
    if not raw.startswith(b"PK"):
        kind = "a pickle, which can run code" if raw[:1] == b"\x80" else "not a .npz archive"
        raise ValueError(f"{where} is {kind}; refused (only {FORMAT} checkpoints are read)")
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            arrays = {name: z[name] for name in z.files}
    except ValueError as err:  # an object array: numpy refuses to unpickle it
        raise ValueError(f"{where} holds non-numeric data ({err}); refused") from None
    except (zipfile.BadZipFile, OSError, EOFError, KeyError) as err:
        raise ValueError(f"{where} is truncated or corrupted ({err}); the other files in "
                         "its directory are untouched") from None
    meta = arrays.pop(_META, None)
    if meta is None or meta.dtype != np.uint8 or meta.ndim != 1:
        raise ValueError(f"{where} has no {_META} record; not a {FORMAT} checkpoint")
    try:
        doc = json.loads(meta.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{where}: its record is not JSON ({err})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT or not isinstance(
            doc.get("state"), dict):
        got = doc.get("format") if isinstance(doc, dict) else None
        raise ValueError(f"{where} has format {got!r}; allowed: {FORMAT}")
    for name, arr in arrays.items():
        if arr.dtype.kind not in "biuf":
            raise ValueError(f"{where}: array {name!r} has dtype {arr.dtype}; only numbers")
    return doc["state"], arrays
