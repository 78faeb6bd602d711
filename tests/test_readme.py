"""Every command the README shows runs, and CI runs the README's test command."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", README, flags=re.S)


def shell_commands() -> list[str]:
    out = []
    for block in blocks("sh"):
        for line in block.splitlines():
            line = re.sub(r"\s+#.*$", "", line).strip()
            if line and not line.startswith("#"):
                out.extend(part.strip() for part in line.split("&&"))
    return out


def mocaprec_exe() -> list[str]:
    script = Path(sys.executable).parent / "mocaprec"
    return [str(script)] if script.exists() else [sys.executable, "-m", "replay.cli"]


MOCAPREC = [c for c in shell_commands() if c.startswith("mocaprec ")]


def test_readme_has_the_two_front_door_commands():
    for marker in ("<!-- try-command -->", "<!-- test-command -->"):
        after = README.split(marker, 1)[1]
        block = re.match(r"\s*```sh\n(.*?)```", after, flags=re.S)
        assert block and len(block.group(1).strip().splitlines()) == 1, marker
    test_line = README.split("<!-- test-command -->", 1)[1].split("```sh\n", 1)[1].split("\n", 1)[0]
    assert test_line.endswith("python -m pytest -W error")
    assert (
        "mocaprec "
        in README.split("<!-- try-command -->", 1)[1].split("```sh\n", 1)[1].split("\n", 1)[0]
    )
    assert len(MOCAPREC) >= 6


def test_ci_runs_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text()
    assert "<!-- test-command -->" in ci and 'eval "$test_command"' in ci
    assert "ruff check" in ci and "ruff format --check" in ci and "mosquitto" in ci


def test_pip_installs_name_real_extras():
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"
    ]
    installs = [c for c in shell_commands() if c.startswith("pip install")]
    assert installs
    for cmd in installs:
        for spec in re.findall(r"\.\[([a-z,]+)\]", cmd):
            assert set(spec.split(",")) <= set(extras), cmd


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """One folder for all README commands, in order: later ones use what earlier ones wrote."""
    return tmp_path_factory.mktemp("readme")


@pytest.mark.parametrize("command", MOCAPREC)
def test_readme_command_runs(command, workdir, data_dir):
    # paths like ../shared/... are relative to the checkout, where a newcomer types them
    args = [str(ROOT / a) if a.startswith("../") else a for a in shlex.split(command)[1:]]
    done = subprocess.run(
        mocaprec_exe() + args, cwd=workdir, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip()
    if "--plot" in args:
        assert (workdir / args[args.index("--plot") + 1]).stat().st_size > 10_000
    if "--json" in args:
        import json

        json.loads(done.stdout)


def test_readme_python_runs(capsys):
    for code in blocks("python"):
        exec(compile(code, "README.md", "exec"), {})
    assert "KeyspaceEvent" in capsys.readouterr().out
