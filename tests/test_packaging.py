"""What the wheel installs: one import name, ``mocaprec``, with the sample clips in it."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_the_wheel_installs_one_top_level_name(tmp_path):
    """engine/, stream/ and replay/ ship as mocaprec.engine, mocaprec.stream and
    mocaprec.replay (PyPI has distributions named stream and replay; engine is a common
    name): nothing else lands at the top of site-packages. Built from a copy of the
    checkout, links kept, so that the build leaves nothing in it."""
    source = tmp_path / "source"
    kept_out = shutil.ignore_patterns(".venv", ".git", "build", "site", "*.egg-info", "__pycache__",
                                      ".*_cache", ".hypothesis")  # fmt: skip
    shutil.copytree(ROOT, source, symlinks=True, ignore=kept_out)
    out = tmp_path / "wheel"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(out), str(source)],
        check=True,
        capture_output=True,
    )
    (wheel,) = out.glob("mocaprec-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"mocaprec"}
    for module in ("engine/motion.py", "stream/service.py", "replay/player.py", "cli/live.py"):
        assert f"mocaprec/{module}" in names
    assert "mocaprec/engine/samples/demo.lib" in names
    assert "mocaprec/engine/samples/LICENSE" in names
    assert not [n for n in names if "__pycache__" in n or n.endswith(".nbi")]
