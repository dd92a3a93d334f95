"""A tiny progress bar on stderr (no tqdm at run time).

``Progress(total, desc)`` then ``update(n, **postfix)`` as work is done and ``close()`` at
the end (or use it as a context manager)::

    with Progress(len(chunks), "fl") as bar:
        for chunk in chunks:
            ...
            bar.update(1, runs=done, diverged=k)

While running it redraws one line (``\\r``) at most every ``min_interval`` seconds:
``desc  42% |########         |  5/12 [3.1s<4.2s, 1.6 it/s] runs=640 diverged=0``.
It stays quiet (no redraws) when the stream is not a terminal or the environment sets
``WMRJAX_NO_PROGRESS=1``, but ``close()`` always prints one final line with the count,
the elapsed time, the rate and the last postfix, so logs keep a record.
"""

from __future__ import annotations

import os
import sys
import time
from typing import Any, TextIO

__all__ = ["Progress", "progress_enabled"]


def progress_enabled(stream: TextIO | None = None) -> bool:
    """Whether live redraws go to ``stream`` (default stderr): a TTY and not disabled."""
    if os.environ.get("WMRJAX_NO_PROGRESS", "").strip() not in ("", "0"):
        return False
    stream = sys.stderr if stream is None else stream
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # closed or not a real file
        return False


def _fmt_seconds(s: float) -> str:
    if s != s or s == float("inf"):  # nan / inf
        return "?"
    if s < 60:
        return f"{s:.1f}s"
    m, s = divmod(round(s), 60)
    if m < 60:
        return f"{m}:{s:02d}"
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}"


def _fmt_value(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


class Progress:
    """A progress bar of ``total`` units (see the module docstring).

    Args:
        total: number of units of work (>= 0; 0 is allowed and gives an empty bar).
        desc: label printed in front.
        stream: where to write (default ``sys.stderr``).
        width: characters of the bar itself.
        min_interval: seconds between two redraws.
        unit: name of a unit in the rate (default ``it``).
    """

    def __init__(self, total: int, desc: str = "", *, stream: TextIO | None = None,
                 width: int = 24, min_interval: float = 0.1, unit: str = "it") -> None:
        if total < 0:
            raise ValueError(f"Progress total={total!r}; allowed: >= 0")
        self.total = int(total)
        self.desc = desc
        self.stream = sys.stderr if stream is None else stream
        self.width = width
        self.min_interval = min_interval
        self.unit = unit
        self.n = 0
        self.postfix: dict[str, Any] = {}
        self.live = progress_enabled(self.stream)
        self.start = time.perf_counter()
        self._last_draw = -float("inf")
        self._closed = False
        if self.live:
            self._draw(force=True)

    # ------------------------------------------------------------------ formatting
    def _line(self, final: bool = False) -> str:
        elapsed = time.perf_counter() - self.start
        rate = self.n / elapsed if elapsed > 0 else float("nan")
        frac = self.n / self.total if self.total else 1.0
        frac = min(max(frac, 0.0), 1.0)
        post = " ".join(f"{k}={_fmt_value(v)}" for k, v in self.postfix.items())
        head = f"{self.desc}: " if self.desc else ""
        rate_s = f"{rate:.3g} {self.unit}/s" if rate == rate else f"? {self.unit}/s"
        if final:
            text = f"{head}{self.n}/{self.total} done in {_fmt_seconds(elapsed)} ({rate_s})"
        else:
            filled = round(frac * self.width)
            bar = "#" * filled + " " * (self.width - filled)
            left = (self.total - self.n) / rate if rate and rate == rate and rate > 0 else float(
                "nan")
            text = (f"{head}{100 * frac:3.0f}% |{bar}| {self.n}/{self.total} "
                    f"[{_fmt_seconds(elapsed)}<{_fmt_seconds(left)}, {rate_s}]")
        return f"{text} {post}".rstrip()

    def _draw(self, force: bool = False) -> None:
        now = time.perf_counter()
        if not force and now - self._last_draw < self.min_interval:
            return
        self._last_draw = now
        try:
            self.stream.write("\r" + self._line() + "\x1b[K")
            self.stream.flush()
        except (OSError, ValueError):  # pragma: no cover - stream went away
            self.live = False

    # ------------------------------------------------------------------------ API
    def update(self, n: int = 1, **postfix: Any) -> None:
        """Add ``n`` done units; keyword arguments replace/extend the shown postfix."""
        self.n += n
        if postfix:
            self.postfix.update(postfix)
        if self.live and not self._closed:
            self._draw(force=self.n >= self.total)

    def set_postfix(self, **postfix: Any) -> None:
        self.postfix.update(postfix)

    def close(self) -> None:
        """Finish: always prints one final line (count, time, rate, postfix)."""
        if self._closed:
            return
        self._closed = True
        line = self._line(final=True)
        try:
            if self.live:
                self.stream.write("\r" + line + "\x1b[K\n")
            else:
                self.stream.write(line + "\n")
            self.stream.flush()
        except (OSError, ValueError):  # pragma: no cover
            pass

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
