"""Real clips shipped with the package (Bandai Namco Research Inc., CC BY-NC 4.0; see README.md here).

Any command that takes a BVH path also takes ``sample:NAME``, and any that
takes a library file takes ``sample:demo`` (the demo's library).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

PREFIX = "sample:"


def sample_names() -> list[str]:
    """Names of the shipped clips (``walk``, ``run``, ...)."""
    folder = resources.files(__name__)
    return sorted(p.name[: -len(".bvh.gz")] for p in folder.iterdir() if p.name.endswith(".bvh.gz"))


def sample_path(name: str) -> Path:
    """Path of a shipped clip by name; ``FileNotFoundError`` lists the names there are."""
    path = Path(str(resources.files(__name__) / f"{name}.bvh.gz"))
    if not path.is_file():
        raise FileNotFoundError(f"no sample clip {name!r}; samples are {', '.join(sample_names())}")
    return path


def library_path(name: str) -> Path:
    """Path of a shipped library by name (``demo``)."""
    path = Path(str(resources.files(__name__) / f"{name}.lib"))
    if not path.is_file():
        raise FileNotFoundError(f"no sample library {name!r}; the shipped library is sample:demo")
    return path


def resolve(arg: str | Path, kind: str = "clip") -> Path:
    """A path as given, or the shipped clip (``kind="clip"``) or library for ``sample:NAME``."""
    text = str(arg)
    if text.startswith(PREFIX):
        name = text[len(PREFIX) :]
        return library_path(name) if kind == "library" else sample_path(name)
    return Path(arg)
