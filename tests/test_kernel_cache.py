"""Compiled kernels are cached per version of all kernel sources, not per file."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import mocaprec.engine
import mocaprec.engine.cascade
import mocaprec.engine.dtw
import mocaprec.engine.features
import mocaprec.engine.kinematics
import mocaprec.engine.online
import mocaprec.engine.semantics
from mocaprec.engine import kernels

ENGINE = Path(mocaprec.engine.__file__).parent


def dispatchers():
    for module in (mocaprec.engine.cascade, mocaprec.engine.dtw, mocaprec.engine.features, mocaprec.engine.kinematics, mocaprec.engine.online,
                   mocaprec.engine.semantics):  # fmt: skip
        for name, obj in vars(module).items():
            if hasattr(obj, "py_func") and getattr(obj, "__module__", "") == module.__name__:
                yield f"{module.__name__}.{name}", obj


def test_every_kernel_is_cached_under_the_digest_of_all_kernel_sources():
    found = list(dispatchers())
    assert len(found) > 10
    assert kernels.CACHE_DIR.endswith(f"numba-{kernels.sources_digest()}")
    for name, d in found:
        assert str(d._cache.cache_path).startswith(kernels.CACHE_DIR), name


def test_a_change_to_any_kernel_module_changes_the_digest(tmp_path):
    """online.py's push kernel has features.py's code kernel compiled into it: editing
    features.py alone must not leave it cached."""
    for p in ENGINE.glob("*.py"):
        shutil.copy(p, tmp_path / p.name)
    before = kernels.sources_digest(tmp_path)
    assert before == kernels.sources_digest(ENGINE)
    features = tmp_path / "features.py"
    features.write_text(features.read_text() + "\n# changed\n")
    after = kernels.sources_digest(tmp_path)
    assert after != before
    # a module without kernels does not count
    (tmp_path / "features.py").write_text((ENGINE / "features.py").read_text())
    retrieval = tmp_path / "retrieval.py"
    retrieval.write_text(retrieval.read_text() + "\n# changed\n")
    assert kernels.sources_digest(tmp_path) == before


def test_a_user_numba_cache_dir_is_respected(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    path = Path(kernels.cache_dir())
    assert path.parent == tmp_path / "mocaprec" and path.name.startswith("numba-")


def test_the_cache_is_never_inside_the_installed_package(tmp_path, monkeypatch):
    """The cache in `site-packages/engine/__pycache__/numba-...` outlived an install: after
    `pip install -e .` in the same venv, `import engine` found that folder (a namespace
    package with nothing in it) and the docs build failed."""
    package = Path(kernels.__file__).resolve().parent
    assert not Path(kernels.CACHE_DIR).resolve().is_relative_to(package)
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    path = Path(kernels.cache_dir())
    assert path.parent == tmp_path / "mocaprec"
    for k in range(kernels.KEPT + 3):  # other checkouts' and versions' caches
        old = tmp_path / "mocaprec" / f"numba-old{k}"
        old.mkdir()
        os.utime(old, (k, k))
    assert Path(kernels.cache_dir()) == path
    kept = sorted(p.name for p in (tmp_path / "mocaprec").iterdir())
    assert len(kept) == kernels.KEPT and path.name in kept and "numba-old0" not in kept
