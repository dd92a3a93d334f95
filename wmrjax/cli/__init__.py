"""What the command-line programs share: one-line errors, typed flags, the flag tables
(:mod:`wmrjax.cli.flags`) and the start-up of a program (:func:`program_start`).

The only part of the library that imports :mod:`argparse`; library calls never need it.
"""

from wmrjax.cli.parsing import (
    CliError,
    OneLineParser,
    floats,
    integer,
    number,
    program_start,
    run_cli,
    run_script,
)

__all__ = ["CliError", "OneLineParser", "floats", "integer", "number", "program_start",
           "run_cli", "run_script"]
