"""Numba options, in one place so that every kernel is compiled the same way.

``cache=True`` keeps compiled kernels between runs; ``nogil=True`` lets the
service run queries in a worker thread while frames keep arriving.
``fastmath`` stays off: kernels use infinities as sentinels and compare
against thresholds exactly, so that online and batch results agree bit for
bit.

Where the cache lives: numba checks a cached kernel against its own source
file only, but our kernels call kernels of other modules (the live push
kernel calls the features' code kernel, the cascade the DTW) and numba
compiles the callee into the caller. Editing ``features.py`` alone would
leave ``online.py``'s cached kernel running the old codes (it did: a live
window's distances differed from the offline query of the same frames). So
every kernel is cached under a directory named for a digest of all kernel
modules' sources: any change to any of them compiles afresh.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

from numba import config, njit

NJIT_OPTIONS = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}

_HERE = Path(__file__).resolve().parent
_MARK = b"from engine._numba import"


def sources_digest(folder: Path = _HERE) -> str:
    """Digest of this module and of every module of ``folder`` that defines kernels."""
    h = hashlib.sha256()
    for path in sorted(folder.glob("*.py")):
        text = path.read_bytes()
        if path.name == "_numba.py" or _MARK in text:
            h.update(path.name.encode() + b"\0" + text + b"\0")
    return h.hexdigest()[:16]


def _writable(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
    except OSError:
        return False
    return True


def _user_cache() -> Path | None:
    try:
        return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "mocaprec"
    except RuntimeError:  # no home directory to be found
        return None


def _cache_dir() -> str:
    """``<base>/numba-<digest>``: in the package's ``__pycache__`` (old digests there are
    removed), or under ``$NUMBA_CACHE_DIR/mocaprec`` when that is set, or in the user's
    cache folder when the package is read-only; "" leaves it to numba."""
    name = f"numba-{sources_digest()}"
    user = os.environ.get("NUMBA_CACHE_DIR")
    for base in [Path(user) / "mocaprec"] if user else [_HERE / "__pycache__", _user_cache()]:
        if base is None:
            continue
        if _writable(base / name):
            if base == _HERE / "__pycache__":  # one version of the sources lives here
                for old in base.glob("numba-*"):
                    if old.name != name:
                        shutil.rmtree(old, ignore_errors=True)
                for old in base.glob("*.nb[ic]"):  # numba's own place, before this scheme
                    old.unlink(missing_ok=True)
            return str(base / name)
    return ""


CACHE_DIR = _cache_dir()


def kernel(func=None, *, inline: bool = False):
    """Compile ``func`` with the project's numba options, cached under :data:`CACHE_DIR`.

    ``@kernel(inline=True)`` marks a per-pair helper that other kernels call in their hot
    loops: numba inlines its body into them. A called kernel that takes arrays pays for
    their reference counts on every call, a large share of a short DTW pair's cost.
    Only the DP row loop is inlined: inlining every helper made the cascade's first
    compile several times longer for no further gain.
    """
    if func is None:
        return lambda f: kernel(f, inline=inline)
    saved = getattr(config, "CACHE_DIR")  # noqa: B009 (numba sets it at import; its stubs do not say)
    setattr(config, "CACHE_DIR", CACHE_DIR)  # noqa: B010 (read when the dispatcher's cache is made)
    try:
        options: dict[str, Any] = {**NJIT_OPTIONS, "inline": "always" if inline else "never"}
        return njit(**options)(func)
    finally:
        setattr(config, "CACHE_DIR", saved)  # noqa: B010
