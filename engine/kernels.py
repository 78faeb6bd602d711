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

That directory is in the user's cache folder (``$XDG_CACHE_HOME/mocaprec``, else
``~/.cache/mocaprec``), or under ``$NUMBA_CACHE_DIR/mocaprec``, never inside the
installed package: a cache folder left in ``site-packages/engine/`` by one install made
``import engine`` find it, an empty namespace package, after the next (editable) one.
The :data:`KEPT` most recently used digests stay; older ones are removed.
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
_MARK = b"from mocaprec.engine.kernels import"


def sources_digest(folder: Path = _HERE) -> str:
    """Digest of this module and of every module of ``folder`` that defines kernels."""
    h = hashlib.sha256()
    for path in sorted(folder.glob("*.py")):
        text = path.read_bytes()
        if path.name == "kernels.py" or _MARK in text:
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


#: digests of the kernels' sources whose caches stay in the cache folder (checkouts and
#: versions side by side); a few MB each
KEPT = 8


def cache_dir() -> str:
    """``<base>/numba-<digest>`` under ``$NUMBA_CACHE_DIR/mocaprec`` when that is set, else
    in the user's cache folder, else in a temporary folder; "" leaves it to numba. The
    oldest digests past :data:`KEPT` are removed."""
    name = f"numba-{sources_digest()}"
    user = os.environ.get("NUMBA_CACHE_DIR")
    bases = [Path(user) / "mocaprec"] if user else [_user_cache()]
    bases.append(Path(tempfile.gettempdir()) / f"mocaprec-{getattr(os, 'getuid', int)()}")
    for base in bases:
        if base is None or not _writable(base / name):
            continue
        os.utime(base / name)  # used now: the oldest go first
        digests = sorted(base.glob("numba-*"), key=lambda d: d.stat().st_mtime, reverse=True)
        for old in digests[KEPT:]:
            shutil.rmtree(old, ignore_errors=True)
        return str(base / name)
    return ""


CACHE_DIR = cache_dir()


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
