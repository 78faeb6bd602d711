"""Writing a benchmark's JSON (its figures, the command that made them, and the machine) and
the markdown tables the docs render of it."""

from __future__ import annotations

import json
import platform
import sys
from collections.abc import Iterable
from pathlib import Path


def markdown(header: Iterable[str], rows: Iterable[Iterable[object]]) -> str:
    """A markdown table of ``header`` and ``rows`` (cells already formatted)."""
    header = list(header)
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    lines += ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]
    return "\n".join(lines)


def write_results(out: str | Path, figures: dict) -> Path:
    """``figures`` plus ``command`` and ``machine`` as JSON at ``out``; prints where."""
    doc = {
        **figures,
        "command": f"python benchmarks/{Path(sys.argv[0]).name} " + " ".join(sys.argv[1:]),
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
    }
    out = Path(out)
    out.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"written to {out}")
    return out
