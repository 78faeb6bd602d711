"""Every command and example the README and the docs show runs, every figure they quote is
its benchmark's JSON, and CI runs the README's test command."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
#: the docs pages in the site's order (mkdocs.yml's nav): examples run in this order after the
#: README's, in one folder
NAV = re.findall(r"^\s+(?:- [^:]+: )?([\w-]+\.md)$", (ROOT / "mkdocs.yml").read_text(), re.M)
PAGES = {name: (ROOT / "docs" / name).read_text() for name in NAV}
DOCS = "\n".join([README, *PAGES.values()])


def blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", DOCS, flags=re.S)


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
    return [str(script)] if script.exists() else [sys.executable, "-m", "mocaprec"]


def live_commands() -> list[str]:
    """The serve / listen / replay lines of the block after ``<!-- live-session -->``."""
    block = README.split("<!-- live-session -->", 1)[1].split("```sh\n", 1)[1].split("```", 1)[0]
    return [re.sub(r"\s+#.*$", "", line).strip() for line in block.splitlines() if line.strip()]


LIVE = live_commands()
#: each distinct command once, in order (the README and the getting-started page both show
#: `mocaprec demo`, 23 s of real time each)
MOCAPREC = list(
    dict.fromkeys(c for c in shell_commands() if c.startswith("mocaprec ") and c not in LIVE)
)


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
    assert "chromium" in ci  # the board's page test
    assert "lint-imports" in ci and "mkdocs build --strict" in ci and "\nmypy" in ci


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


@pytest.mark.slow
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
    if args[0] == "eval":
        assert_eval_figures(done.stdout)


def assert_eval_figures(out: str) -> None:
    """The docs' figures of their `mocaprec eval` command are those the command prints."""
    text = " ".join(DOCS.split())
    said = re.search(
        r"walk precision ([\d.]+) and recall ([\d.]+), run \(dashes counted as runs\) ([\d.]+) "
        r"and ([\d.]+), accuracy ([\d.]+) \(the vote alone ([\d.]+)\) over the (\d+) walks, "
        r"runs and dashes\..*? Of its (\d+) clips of contents the library has not .*?, (\d+) said",
        text,
    )
    assert said, "the README's eval figures moved: update this test"
    walk_p, walk_r, run_p, run_r, accuracy, vote, queries, others, unknown = said.groups()
    rows = {m[0]: m[1:] for m in re.findall(r"^  (\w+) +(\d+) +([\d.]+) +([\d.]+) ", out, re.M)}
    assert rows["walk"][1:] == (walk_p, walk_r) and rows["run"][1:] == (run_p, run_r), out
    assert int(rows["walk"][0]) + int(rows["run"][0]) == int(queries)
    assert f"accuracy {accuracy} (the vote alone {vote})" in out
    assert f"{others} queries of labels the library has not" in out
    assert f": {unknown} said unknown" in out


@pytest.mark.slow
def test_readme_live_session_runs(workdir):
    """The three terminals of the README at once (on free ports instead of 9000/9001)."""
    import signal
    import socket

    serve_cmd, listen_cmd, replay_cmd = LIVE
    assert serve_cmd.startswith("mocaprec serve") and listen_cmd.startswith("mocaprec listen")
    assert replay_cmd.startswith("mocaprec replay")
    ports = []
    for _ in range(2):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            ports.append(s.getsockname()[1])
    p_in, p_out = (f"127.0.0.1:{p}" for p in ports)

    def start(cmd: str, *extra: str) -> subprocess.Popen:
        args = mocaprec_exe() + shlex.split(cmd)[1:] + list(extra)
        return subprocess.Popen(
            args, cwd=workdir, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )

    listen = start(listen_cmd, "--osc", p_out)
    serve = start(serve_cmd, "--osc-in", p_in, "--osc-out", p_out)
    try:
        assert "listening for OSC on" in serve.stdout.readline()
        assert "OSC on" in listen.stderr.readline()
        args = shlex.split(replay_cmd)[1:] + ["--osc", p_in, "--quiet"]
        done = subprocess.run(
            mocaprec_exe() + args, cwd=workdir, capture_output=True, text=True, timeout=120
        )
        assert done.returncode == 0, done.stderr
    finally:
        serve.send_signal(signal.SIGTERM)  # first: its shutdown says "lost" to the listener
        _, serve_err = serve.communicate(timeout=30)
        time.sleep(0.3)
        listen.send_signal(signal.SIGTERM)
        listen_out, _ = listen.communicate(timeout=30)
    assert serve.returncode == 0 and listen.returncode == 0, serve_err
    heard = [line.split() for line in listen_out.splitlines() if "alice" in line]
    labels = [w[w.index("label") + 1] for w in heard if "label" in w]
    assert "walk" in labels and labels[-1] == "run"
    assert any("knn" in w for w in heard) and any("lost" in w for w in heard)


def test_readme_python_runs(capsys):
    for code in blocks("python"):
        exec(compile(code, "README.md or docs/", "exec"), {})
    out = capsys.readouterr().out
    assert "KeyspaceEvent" in out
    assert " 2.00 s run (" in out and "nearest dataset-2_run_" in out  # the windows example
    assert "camera keypoints: walk" in out
    assert "serve reads cam frame 0: 16 joints" in out  # the python-osc sender
    assert re.search(r"\[\(\d+\.\d, 'run'\)(, \(\d+\.\d, '\w[\w-]*'\))*\]", out)  # asyncio


def test_the_asyncio_embedding_example_is_short_and_uses_only_the_facade():
    """The docs' asyncio program (the recognizer in someone else's event loop) is at most 12
    lines of code, and every example names only what ``import mocaprec`` gives."""
    (embedded,) = [b for b in blocks("python") if "async def main" in b]
    lines = [line for line in embedded.splitlines() if line.strip()]
    assert len(lines) <= 12, len(lines)
    for block in blocks("python"):
        assert not re.search(r"mocaprec\.(engine|stream|replay)\b", block), block[:80]


def committed(name: str) -> tuple[dict, str]:
    """A committed benchmark JSON, and the README's and docs' text with line breaks as spaces."""
    import json

    report = json.loads((ROOT / "benchmarks" / "results" / name).read_text())
    return report, " ".join(DOCS.split())


@pytest.mark.parametrize(
    ("page", "benchmark"),
    [
        ("results.md", "eval_generalization"),
        ("limits.md", "bench_hostile"),
        ("scale.md", "bench_scale"),
        ("scale.md", "bench_scale.curve"),
        ("results.md", "eval_retrieval"),
        ("speed.md", "bench_replay"),
        ("scale.md", "index_choice"),
        ("scale.md", "embedding_choice"),
        ("scale.md", "embedding_choice.projections"),
        ("scale.md", "index_shifts"),
        ("scale.md", "candidates_choice"),
        ("results.md", "eval_retrieval.quality"),
        ("results.md", "eval_retrieval.other_performers"),
        ("speed.md", "bench_load"),
        ("speed.md", "bench_stream"),
        ("model.md", "eval_captures"),
        ("wire-format.md", "eval_windows"),
    ],
)
def test_result_tables_are_rendered_from_their_json(page, benchmark):
    """A table marker in a page becomes its benchmark's ``markdown_table`` of the committed
    JSON when the site is built (docs/hooks.py), with the command that made it."""
    import json

    sys.path.insert(0, str(ROOT / "benchmarks"))
    sys.path.insert(0, str(ROOT / "docs"))
    try:
        from hooks import render

        name, _, part = benchmark.partition(".")
        module = __import__(name)
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
        sys.path.remove(str(ROOT / "docs"))
    marker = f"<!-- table: {benchmark} -->"
    assert marker in PAGES[page]
    report = json.loads((ROOT / "benchmarks" / "results" / f"{name}.json").read_text())
    markdown_table = getattr(module, f"{part}_table") if part else module.markdown_table
    rendered = render(PAGES[page])
    assert marker not in rendered and markdown_table(report) in rendered
    assert f"From `{report['command'].strip()}`" in rendered
    # a figure changed in the JSON changes the page
    if benchmark == "eval_generalization":
        next(iter(report["cells"].values()))["combined"]["accuracy"] = 0.1234
    elif benchmark == "bench_scale":
        report["rows"][0]["segments"] = 123456
    elif benchmark == "bench_scale.curve":
        report["rows"][-1]["curve"][0]["p50"] = 99.0
    elif benchmark == "eval_retrieval":
        report["table2"]["N=200 A(40)"]["all"]["ms"] = 123.0
    elif benchmark == "eval_retrieval.quality":
        report["B->A"]["cascade_knn_only"]["_accuracy"] = 0.1234
    elif benchmark == "eval_retrieval.other_performers":
        report["other_performers"]["contents"]["walk"]["jittered"]["0.05"]["label"] = 123
    elif benchmark == "bench_replay":
        report["rows"]["osc"]["frames_per_second"] = 1.0
    elif benchmark == "eval_captures":
        report["variants"]["mirrored"]["live"]["label"] = 123
    elif benchmark == "eval_windows":
        report["rows"][0]["accuracy_vote_only"] = 0.1234
    elif benchmark == "bench_load":
        report["features"]["online_us_per_frame"] = 99.0
    elif benchmark == "bench_stream":
        report["rows"][0]["mocaprec"]["match_ms"]["p99"] = 99.0
    elif benchmark == "index_choice":
        report["rows"]["hnswlib HNSW M16, ef = k"]["ms"] = 99.0
    elif benchmark == "embedding_choice":
        report["rows"][0]["recall_top5"] = 0.1234
    elif benchmark == "embedding_choice.projections":
        report["projections"][0]["search_ms"] = 99.0
    elif benchmark == "index_shifts":
        next(iter(report["shifts"].values()))["windows"] = 12345
    elif benchmark == "candidates_choice":
        report["rows"][0]["counts"][0]["speedup"] = 99.0
    else:
        report["rows"][0]["labels"] = 123456
    assert markdown_table(report) not in rendered


def test_the_cli_reference_is_every_command_s_help():
    sys.path.insert(0, str(ROOT / "docs"))
    try:
        from hooks import cli_reference
    finally:
        sys.path.remove(str(ROOT / "docs"))
    text = cli_reference()
    for command in (
        "inspect",
        "library build",
        "query",
        "eval",
        "serve",
        "listen",
        "replay",
        "demo",
    ):
        assert f"`mocaprec {command}`" in text, command
    assert "--max-performers" in text and "--mqtt-password-file" in text


def test_the_readme_is_a_front_door_and_the_docs_are_all_in_the_site():
    assert len(README.splitlines()) <= 250
    pages = {p.name for p in (ROOT / "docs").glob("*.md")}
    assert pages == set(NAV), "every docs page in mkdocs.yml's nav, and only those"
    for link in re.findall(r"\]\((docs/[\w-]+\.md)\)", README):
        assert (ROOT / link).exists(), link
    assert "Bandai Namco Research Inc." in README  # the clips' attribution, where they ship


#: figures that choose which row is quoted, not quoted themselves: kept as they are
SELECTORS = {"floor", "performers", "count_weight", "dim"}


#: figures that choose a row of a list (the curves' candidates), kept there only
ROW_SELECTORS = {"candidates"}


def _shifted(doc, in_list: bool = False):
    """Every figure of a JSON document moved (booleans and row selectors kept)."""
    if isinstance(doc, dict):
        kept = SELECTORS | (ROW_SELECTORS if in_list else set())
        return {k: v if k in kept else _shifted(v) for k, v in doc.items()}
    if isinstance(doc, list):
        return [_shifted(v, in_list=True) for v in doc]
    if isinstance(doc, bool) or not isinstance(doc, int | float):
        return doc
    return doc * 3 + 7 if isinstance(doc, int) else doc * 1.37 + 1.111


def test_figures_in_the_docs_are_rendered_from_their_json():
    """``{{NAME:figure}}`` in a page is ``benchmarks/NAME.py``'s figure of the committed JSON
    when the site is built: every one resolves, and each moves with its JSON."""
    sys.path.insert(0, str(ROOT / "docs"))
    try:
        import hooks
    finally:
        sys.path.remove(str(ROOT / "docs"))
    markers = sorted(set(hooks.FIGURE.findall("\n".join(PAGES.values()))))
    assert len(markers) >= 50
    for name, text in PAGES.items():
        rendered = hooks.render(text)
        assert "{{" not in rendered, name
        assert rendered == hooks.render(text)  # a rebuild changes nothing
    for name, key in markers:
        quoted = hooks.figure(name, key)
        moved = hooks.figure(name, key, load=lambda n: _shifted(hooks.committed(n)))
        assert moved != quoted, (name, key)


@pytest.mark.slow
def test_the_api_reference_renders_every_name_of_the_facade(tmp_path):
    """Every name ``mocaprec`` exports has an entry on the API page, its docstring rendered
    (Google style: an ``Attributes`` section is a table, no Sphinx role printed as text)."""
    import mocaprec

    site = tmp_path / "site"
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet", "-d",
                    str(site)], cwd=ROOT, check=True, capture_output=True, env=env)  # fmt: skip
    page = (site / "api" / "index.html").read_text()
    rendered = set(re.findall(r'id="mocaprec\.([A-Za-z_]+)"', page))
    assert set(mocaprec.__all__) - {"__version__"} <= rendered
    assert not re.search(r":(?:func|class|mod|meth|attr|data|exc):<code>", page)
    assert page.count("Attributes") >= 5
