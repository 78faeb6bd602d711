"""The test suite's time, before and after a change, side by side in one run; and the suite
beside busy loops, to show it does not wait on the wall clock.

Run from the project root::

    python benchmarks/bench_suite.py                      # a97b67c (before issue 41) and HEAD
    python benchmarks/bench_suite.py --commits HEAD --busy 2 --runs 3 --out bench_suite_busy

Each commit is checked out in a folder of its own (``git worktree``, beside a link to
``../shared``) and its suite runs with this environment's interpreter, the checkout first on
``PYTHONPATH``: the README's test command (``python -m pytest -W error``) with
``--durations=20`` (and ``--pytest-args``). ``--busy N`` runs N processes of a busy loop beside it (a CPU hog on
each of N cores). Written per run: the wall time, what pytest counted (passed, failed,
errors) and the 20 slowest; per commit, the ``assert`` statements of its tests (the
suite's assertions, counted in the source).
"""

from __future__ import annotations

import argparse
import ast
import multiprocessing
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import markdown, write_results  # noqa: E402

BEFORE = "a97b67c"  # main when issue 41 (the house, second step) was taken up
COMMAND = [sys.executable, "-m", "pytest", "-W", "error", "-q", "-p", "no:cacheprovider"]


def busy_loop() -> None:  # pragma: no cover - a CPU hog, killed at the end
    while True:
        pass


def assertions(tests: Path) -> int:
    """The ``assert`` statements in a checkout's tests."""
    return sum(
        isinstance(node, ast.Assert)
        for path in tests.glob("*.py")
        for node in ast.walk(ast.parse(path.read_text()))
    )


def checkout(commit: str, folder: Path) -> Path:
    """``commit`` checked out under ``folder/main``, ``folder/shared`` the data's link."""
    main = folder / "main"
    subprocess.run(["git", "worktree", "add", "--detach", str(main), commit], cwd=ROOT,
                   check=True, capture_output=True)  # fmt: skip
    (folder / "shared").symlink_to(ROOT.parent / "shared")
    return main


def summary(out: str) -> dict:
    """pytest's last line, counted, and its slowest tests."""
    counts = {k: int(n) for n, k in re.findall(r"(\d+) (passed|failed|errors?|skipped)", out)}
    counts["errors"] = counts.pop("error", 0) + counts.pop("errors", 0)
    slowest = [
        {"seconds": float(s), "test": t}
        for s, t in re.findall(r"^([\d.]+)s (?:call|setup|teardown) +(\S+)", out, re.M)
    ]
    failed = re.findall(r"^(?:FAILED|ERROR) (\S+)", out, re.M)
    return {**counts, "failures": failed, "slowest": slowest[:20]}


def run_suite(main: Path, busy: int, extra: list[str]) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "MOCAPREC_DATA"}  # ../shared's clips
    env["PYTHONPATH"] = str(main)
    hogs = [multiprocessing.Process(target=busy_loop, daemon=True) for _ in range(busy)]
    for h in hogs:
        h.start()
    started = time.perf_counter()
    try:
        done = subprocess.run([*COMMAND, "--durations=20", *extra], cwd=main, env=env,
                              capture_output=True, text=True)  # fmt: skip
    finally:
        for h in hogs:
            h.kill()
    seconds = time.perf_counter() - started
    print(done.stdout.strip().splitlines()[-1] if done.stdout.strip() else done.stderr[-500:])
    return {"seconds": round(seconds, 1), "returncode": done.returncode, **summary(done.stdout)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--commits", nargs="+", default=[BEFORE, "HEAD"],
                        help="commits to time, in this order (default: %(default)s)")  # fmt: skip
    parser.add_argument("--runs", type=int, default=1, help="runs of each (default: 1)")
    parser.add_argument("--busy", type=int, default=0,
                        help="busy loops beside the suite, one a core (default: 0)")  # fmt: skip
    parser.add_argument("--pytest-args", default="",
                        help="more arguments to pytest, e.g. '-n 0': one process")  # fmt: skip
    parser.add_argument("--out", default="bench_suite",
                        help="benchmarks/results/OUT.json (default: %(default)s)")  # fmt: skip
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_suite-"))
    commits: dict[str, dict] = {}
    try:
        mains = {}
        for commit in args.commits:
            sha = subprocess.run(["git", "rev-parse", "--short", commit], cwd=ROOT, check=True,
                                 capture_output=True, text=True).stdout.strip()  # fmt: skip
            mains[commit] = checkout(sha, work / sha)
            commits[commit] = {"commit": sha, "assertions": assertions(mains[commit] / "tests"),
                               "runs": []}  # fmt: skip
        for k in range(args.runs):
            for commit, main in mains.items():  # alternated: the machine's drift shared
                print(f"run {k + 1} of {args.runs}: {commit} ({commits[commit]['commit']})")
                commits[commit]["runs"].append(run_suite(main, args.busy, args.pytest_args.split()))
    finally:
        for main in mains.values():
            subprocess.run(["git", "worktree", "remove", "--force", str(main)], cwd=ROOT,
                           capture_output=True)  # fmt: skip
        shutil.rmtree(work, ignore_errors=True)
    doc = {"busy": args.busy, "commits": commits}
    print(markdown_table(doc))
    write_results(ROOT / "benchmarks" / "results" / f"{args.out}.json", doc)


def markdown_table(doc: dict) -> str:
    """A row a run: its commit, wall time, what pytest counted, the tests' assertions."""
    rows = []
    for name, c in doc["commits"].items():
        for k, r in enumerate(c["runs"]):
            rows.append([f"{name} ({c['commit']})", k + 1, f"{r['seconds']:.0f}",
                         r.get("passed", 0), r.get("failed", 0) + r["errors"],
                         c["assertions"]])  # fmt: skip
    header = ["commit", "run", "seconds", "passed", "failed", "assert statements"]
    return markdown(header, rows)


def figures(load) -> dict[str, str]:
    """The docs' figures: the suite's time before and after, and the loaded runs' failures."""
    doc, busy = load("bench_suite"), load("bench_suite_busy")
    before, after = (min(r["seconds"] for r in c["runs"]) for c in doc["commits"].values())
    loaded = busy["commits"]["HEAD"]["runs"]
    return {
        "before": f"{before:.0f} s",
        "after": f"{after:.0f} s",
        "busy_failed": str(sum(r.get("failed", 0) + r["errors"] for r in loaded)),
        "busy_seconds": ", ".join(f"{r['seconds']:.0f}" for r in loaded),
    }


if __name__ == "__main__":
    main()
