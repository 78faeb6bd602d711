"""Every command and example the README and the docs show runs, every figure they quote is
its benchmark's JSON, and CI runs the README's test command."""

from __future__ import annotations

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
MOCAPREC = [c for c in shell_commands() if c.startswith("mocaprec ") and c not in LIVE]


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


def test_readme_query_times_are_those_of_the_committed_run():
    """Table 2 and the missed targets in the README are eval_retrieval.json's, as rounded."""
    import json

    report = json.loads((ROOT / "benchmarks" / "results" / "eval_retrieval.json").read_text())
    rows = re.findall(r"^\| A\((\d+)\) \| (\d+) \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \| ([\d.]+)x "
                      r"\(([\d.]+)–([\d.]+)\) \|", DOCS, flags=re.M)  # fmt: skip
    assert len(rows) == len(report["table2"]) == 8
    for length, n, ms_all, ms_cascade, ms_exact, ratio, low, high in rows:
        row = report["table2"][f"N={n} A({length})"]
        assert [ms_all, ms_cascade, ms_exact] == [
            f"{row[m]['ms']:.2f}" for m in ("all", "cascade", "exact")
        ]
        assert ratio == f"{row['all_over_cascade']:.1f}"
        assert [low, high] == [f"{q:.1f}" for q in row["all_over_cascade_quartiles"]]
    missed = [t for t in report["targets"] if not t["met"]]
    listed = re.findall(r"^- (.+): ([\d.]+) \(goal ([\d.]+), short by ([\d.]+)\)$", DOCS, re.M)
    assert listed == [
        (t["target"], f"{t['reached']:.2f}", f"{t['goal']:g}", f"{t['short_by']:.2f}")
        for t in missed
    ]


def committed(name: str) -> tuple[dict, str]:
    """A committed benchmark JSON, and the README's and docs' text with line breaks as spaces."""
    import json

    report = json.loads((ROOT / "benchmarks" / "results" / name).read_text())
    return report, " ".join(DOCS.split())


def test_readme_rule_label_figures_are_those_of_the_committed_run():
    """The walk-or-run limit in "Known limits" quotes rule_labels.json, as rounded."""
    report, text = committed("rule_labels.json")
    g = report["gaits"]
    assert (
        f"finds {g['right']} of the {g['clips']} walks, turning walks and runs labelled right "
        f"and {g['unknown']} `unknown` from start to end, {g['unknown_walk_and_run_by_turns']} "
        "of those with walk and run windows by turns"
    ) in text
    style = g["unknown_by_style"]
    assert (
        f'({style["dataset-2 walks active"]} of the {g["unknown"]} dataset-2\'s "active" walks, '
        in text
    )
    assert f'{style["dataset-2 runs elderly"]} its "elderly" runs)' in text
    rates = {k: v[1] for k, v in report["step_rates"]["by_group"].items()}
    assert (
        f"Those walks step at {rates['dataset-2 walks, unknown']:.2f} alternations a second and "
        f"foot (median of their windows, timed from the changes), those runs at "
        f"{rates['dataset-2 runs, unknown']:.2f}, the labelled dataset-2 walks at "
        f"{rates['dataset-2 walks, labelled']:.2f} and runs at "
        f"{rates['dataset-2 runs, labelled']:.2f}"
    ) in text


def test_readme_keypoint_trunk_figures_are_those_of_the_committed_run():
    """The still-height and trunk-share figures in "The 16-joint model" quote
    keypoint_trunk.json, as rounded."""
    report, text = committed("keypoint_trunk.json")
    s = report["still_height"]
    assert (
        f"of the {s['in_place_clips']} Bandai walks, runs and dashes in place the least varies "
        f"by {s['in_place_lowest']:g} ({s['in_place_lowest_over_used']:g} times that)"
    ) in text
    assert (
        f"the most by {s['centred_highest']:g} ({s['centred_highest_over_used']:g} times)" in text
    )
    sh = report["shares"]
    used = ", ".join(f"{sh[k]['used']:g}" for k in ("root", "spine", "neck"))
    medians = f"{sh['root']['median']:g}, {sh['spine']['median']:g} and {sh['neck']['median']:g}"
    assert f"({used}: the Bandai walks' medians are {medians})" in text
    r = report["runs_about_their_root"]
    assert (
        f"of dataset-2's {r['clips']} runs about their root, {r['run_with_height_from_feet']} say "
        f"run with the height from the feet, {r['run_with_travel_alone']} with the travel alone"
    ) in text


def test_readme_keypoint_stream_figures_are_those_of_the_committed_run():
    """The keypoints form's streaming paragraph quotes bench_stream_keypoints.json, as
    rounded, beside the frame form's decode time it is compared with."""
    report, text = committed("bench_stream_keypoints.json")
    frame_form, _ = committed("bench_stream.json")
    rows = {r["transport"]: r for r in report["rows"] if r["performers"] == 32}
    osc, mqtt = rows["osc"], rows["mqtt"]
    assert (
        f"decoded a frame message in {report['decode_us']['mocaprec']:.1f} µs against the frame "
        f"form's run's {frame_form['decode_us']['mocaprec']:.1f})"
    ) in text
    assert all(
        r["mocaprec"]["dropped_queue"] + r["mocaprec"]["dropped_kernel"] == 0 for r in rows.values()
    )
    m_osc, m_mqtt = osc["mocaprec"], mqtt["mocaprec"]
    assert (
        f"p99 frame-to-label {m_osc['label_ms']['p99']:.2f} ms and {m_mqtt['label_ms']['p99']:.2f} ms, "
        f"a window's match out {m_osc['match_ms']['p50']:.1f} and {m_mqtt['match_ms']['p50']:.1f} ms"
    ) in text
    assert (
        f"the whole service {m_osc['cpu_us_per_frame']:.0f} µs a frame over OSC (the bare python-osc "
        f"server that only counts: {osc['bare']['cpu_us_per_frame']:.0f}) and "
        f"{m_mqtt['cpu_us_per_frame']:.0f} over MQTT (the bare subscriber: "
        f"{mqtt['bare']['cpu_us_per_frame']:.0f})"
    ) in text
    assert (
        f"the per-frame work {m_osc['work_us_per_frame']:.1f} and {m_mqtt['work_us_per_frame']:.1f} "
        f"µs, {osc['work_over_bare']:.0%} and {mqtt['work_over_bare']:.0%} of the bare transports'"
    ).replace("%", " %") in text


def test_readme_replay_rates_are_those_of_the_committed_run():
    """The replay table quotes bench_replay.json, as rounded."""
    report, _ = committed("bench_replay.json")
    names = {
        "osc": "`replay` over OSC",
        "osc keypoints": "`replay` over OSC, keypoints form",
        "python-osc SimpleUDPClient": "bare python-osc `SimpleUDPClient.send_message`, same message",
        "mqtt json": "`replay` over MQTT, JSON payload (QoS 0)",
        "mqtt json keypoints": "`replay` over MQTT, JSON payload, keypoints form",
        "mqtt binary": "`replay` over MQTT, binary payload (QoS 0)",
        "mqtt binary keypoints": "`replay` over MQTT, binary payload, keypoints form",
    }
    assert set(report["rows"]) == set(names)
    for key, row in report["rows"].items():
        rate = row["frames_per_second"]
        runs = row["trials_frames_per_second"]
        line = (
            f"| {names[key]} | {rate:,.0f} | {rate / report['stream_benchmark_max_offered']:.1f} "
            f"| {min(runs):,.0f}–{max(runs):,.0f} |"
        )
        assert line in DOCS, line
    assert "each row the median of 3 runs" in " ".join(DOCS.split())
    assert all(len(row["trials_frames_per_second"]) == 3 for row in report["rows"].values())


@pytest.mark.parametrize(
    ("page", "benchmark"),
    [("results.md", "eval_generalization"), ("limits.md", "bench_hostile")],
)
def test_result_tables_are_rendered_from_their_json(page, benchmark):
    """A table marker in a page becomes its benchmark's ``markdown_table`` of the committed
    JSON when the site is built (docs/hooks.py), with the command that made it."""
    import json

    sys.path.insert(0, str(ROOT / "benchmarks"))
    sys.path.insert(0, str(ROOT / "docs"))
    try:
        from hooks import render

        module = __import__(benchmark)
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
        sys.path.remove(str(ROOT / "docs"))
    marker = f"<!-- table: {benchmark} -->"
    assert marker in PAGES[page]
    report = json.loads((ROOT / "benchmarks" / "results" / f"{benchmark}.json").read_text())
    rendered = render(PAGES[page])
    assert marker not in rendered and module.markdown_table(report) in rendered
    assert f"From `{report['command'].strip()}`" in rendered
    # a figure changed in the JSON changes the page
    if benchmark == "eval_generalization":
        next(iter(report["cells"].values()))["combined"]["accuracy"] = 0.1234
    else:
        report["rows"][0]["labels"] = 123456
    assert module.markdown_table(report) not in rendered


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


def test_readme_held_apart_windows_are_the_committed_run():
    report, text = committed("eval_windows.json")
    a_lib, b_lib = report["held_apart"]
    assert (
        f"{a_lib['accuracy']:.3f} ({a_lib['accuracy_vote_only']:.3f}) of {a_lib['windows']} "
        f"windows of session B, {b_lib['accuracy']:.3f} ({b_lib['accuracy_vote_only']:.3f}) of "
        f"{b_lib['windows']} windows of session A"
    ) in text
    assert f"error {a_lib['calibration']['ece']:.3f} and {b_lib['calibration']['ece']:.3f}" in text
    assert a_lib["unknown"] == b_lib["unknown"] == 0.0  # "none `unknown`"


def test_readme_flight_figures_are_the_committed_run():
    report, text = committed("gait_flight.json")
    rows = {r["clips"]: r for r in report["rows"]}
    runs = [
        rows[f"dataset-2 {s} run"]["flight"][1]
        for s in ("active", "exhausted", "masculine", "normal")
    ]
    assert (
        f"frames in flight {rows['dataset-2 elderly run']['flight'][2]:.3f} at the 90th percentile "
        f"of their clips, the other dataset-2 groups' runs {min(runs):.3f}–{max(runs):.3f} at the "
        f"median, walks {rows['dataset-2 normal walk']['flight'][1]:.3f}–"
        f"{rows['dataset-2 active walk']['flight'][1]:.3f}"
    ) in text
    assert f"no ground, {rows['CMU walk']['flight'][1]:.3f})" in text


def test_readme_calibration_figures_are_the_committed_run():
    report, text = committed("eval_generalization.json")
    ece = report["ece_as_captured"]
    a, b, one = (ece[f"{g} / as captured"] for g in ("dataset-2 active, elderly, exhausted",
                 "dataset-2 masculine, normal", "dataset-1 performers"))  # fmt: skip
    assert f"as captured ({a:.3f} and {b:.3f}, the ECE column" in text
    assert f"missed by dataset-1's performers ({one:.3f}:" in text
    worst = max(c["calibration"]["ece"] for c in report["cells"].values() if "calibration" in c)
    assert f"(up to {worst:.3f} at tempo ×1.4)" in text


def test_readme_open_set_figures_are_the_committed_run():
    report, text = committed("eval_generalization.json")
    learned = next(c for c in report["open_set"]["curve"] if c["reject_factor"] == 1.0)
    without = report["open_set"]["without_hand_rise"]
    assert (
        f"waving or raised: {learned['goodbyes_right']:.3f} ({without['goodbyes_right']:.3f} "
        "without the hands' rise"
    ) in text
    assert f"the distractors said `unknown` {without['distractors_unknown']:.3f} without it" in text
