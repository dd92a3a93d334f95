"""Files: atomic writes and output folders (:mod:`~wmrjax.io.atomic`), gains files
(:mod:`~wmrjax.io.gains`, format ``wmrjax-gains/1``) and a trajectory as a CSV table
(:mod:`~wmrjax.io.tables`)."""

from wmrjax.io.atomic import (
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_text,
    check_out_dir,
    prepare_out_dir,
)
from wmrjax.io.gains import gains_to_dict, load_gains, save_gains
from wmrjax.io.tables import trajectory_table, write_csv, write_trajectory_csv

__all__ = ["atomic_write_bytes", "atomic_write_json", "atomic_write_text", "check_out_dir",
           "gains_to_dict", "load_gains", "prepare_out_dir", "save_gains", "trajectory_table",
           "write_csv", "write_trajectory_csv"]
