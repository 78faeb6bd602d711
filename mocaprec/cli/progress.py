"""A dependency-free progress bar for long work (library builds, benchmarks).

Draws on a terminal (``\\r`` updates, at most ten a second); on a pipe or a
file it writes nothing until the end, then one summary line, so logs stay clean.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Iterator
from typing import TextIO, TypeVar

T = TypeVar("T")


def progress(
    items: Iterable[T], total: int | None = None, label: str = "", stream: TextIO | None = None
) -> Iterator[T]:
    """Yield ``items``, drawing ``label [#####.....] i/total  rate/s  eta`` on ``stream`` (stderr)."""
    stream = stream or sys.stderr
    if total is None:
        try:
            total = len(items)  # type: ignore[arg-type]
        except TypeError:
            total = None
    live = hasattr(stream, "isatty") and stream.isatty()
    start = last = time.perf_counter()
    done = 0

    def line() -> str:
        elapsed = time.perf_counter() - start
        rate = done / elapsed if elapsed > 0 else 0.0
        if total:
            filled = int(30 * done / total)
            eta = (total - done) / rate if rate > 0 else 0.0
            return (
                f"{label} [{'#' * filled}{'.' * (30 - filled)}] {done}/{total} "
                f"{rate:,.1f}/s eta {eta:,.0f}s"
            )
        return f"{label} {done} {rate:,.1f}/s"

    for item in items:
        yield item
        done += 1
        now = time.perf_counter()
        if live and now - last >= 0.1:
            last = now
            stream.write("\r" + line())
            stream.flush()
    elapsed = time.perf_counter() - start
    stream.write(("\r" if live else "") + line() + f" in {elapsed:,.1f}s\n")
    stream.flush()
