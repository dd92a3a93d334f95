"""Files: atomic writes and output folders (:mod:`~wmrjax.io.atomic`), gains files
(:mod:`~wmrjax.io.gains`, format ``wmrjax-gains/1``)."""

from wmrjax.io.atomic import (
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_text,
    prepare_out_dir,
)
from wmrjax.io.gains import gains_to_dict, load_gains, save_gains

__all__ = ["atomic_write_bytes", "atomic_write_json", "atomic_write_text", "gains_to_dict",
           "load_gains", "prepare_out_dir", "save_gains"]
