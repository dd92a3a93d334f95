"""Shared command-line plumbing: one-line errors with exit status 2, per-axis numbers."""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any, NoReturn

__all__ = ["CliError", "OneLineParser", "floats", "integer", "number", "program_start",
           "run_cli", "run_script"]


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a bad option is one line on stderr (no usage dump) and exit 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def integer(option: str, minimum: int | None = None):
    """An argparse ``type`` for one integer (``>= minimum`` if given); a bad value raises
    ``argparse.ArgumentTypeError`` naming the option, the value and what is allowed."""
    allowed = "an integer" if minimum is None else f"an integer >= {minimum}"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{option}={text!r} is not an integer; allowed: {allowed}") from None
        if minimum is not None and value < minimum:
            raise argparse.ArgumentTypeError(
                f"{option}={value} is not allowed; allowed: {allowed}")
        return value

    return parse


def number(option: str):
    """An argparse ``type`` for one finite number."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{option}={text!r} is not a number") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{option}={text!r} must be finite")
        return value

    return parse


def floats(option: str, count: tuple[int, ...], positive: bool = False,
           nonnegative: bool = False):
    """An argparse ``type`` for comma-separated numbers, e.g. ``--kp 25`` or ``--kp 25,20``.

    ``count`` lists the allowed lengths. The returned callable raises
    ``argparse.ArgumentTypeError`` with a message naming the option and the rule.
    """

    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(v) for v in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{option}={text!r} is not a comma-separated list of numbers") from None
        if len(values) not in count:
            allowed = " or ".join(str(c) for c in count)
            raise argparse.ArgumentTypeError(f"{option}={text!r} needs {allowed} numbers")
        if not all(math.isfinite(v) for v in values):
            raise argparse.ArgumentTypeError(f"{option}={text!r} must be finite")
        if positive and any(v <= 0 for v in values):
            raise argparse.ArgumentTypeError(f"{option}={text!r} must be > 0")
        if nonnegative and any(v < 0 for v in values):
            raise argparse.ArgumentTypeError(f"{option}={text!r} must be >= 0")
        return values

    return parse


def run_cli(main: Any, argv: list[str] | None, prog: str) -> int:
    """Run ``main(argv)``, turning user errors into one line on stderr and status 2;
    returns the exit status (argparse's own exit, e.g. for ``--help``, included)."""
    try:
        return int(main(argv) or 0)
    except (CliError, ValueError, TypeError) as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except SystemExit as exc:  # argparse (OneLineParser) already printed its one line
        return exc.code if isinstance(exc.code, int) else 2


def run_script(main: Any, prog: str) -> int:
    """A program's ``__main__`` and console script: :func:`program_start` (before JAX
    starts), then :func:`run_cli` of ``main`` on ``sys.argv``."""
    program_start()
    return run_cli(main, None, prog)


def program_start() -> None:
    """What every command-line program does first, before JAX starts: one CPU device per
    core (:func:`wmrjax.runtime.sharding.cpu_device_per_core`) and XLA-CPU's code generation flags
    (:func:`wmrjax.runtime.cpu_codegen.use_cpu_codegen_flags`). Called from the programs'
    ``__main__`` blocks, not on import: a process that imports a program keeps its own
    devices and flags. The notebooks call it in their import cell, before JAX starts."""
    from wmrjax.runtime.cpu_codegen import use_cpu_codegen_flags
    from wmrjax.runtime.sharding import cpu_device_per_core

    cpu_device_per_core()
    use_cpu_codegen_flags()
