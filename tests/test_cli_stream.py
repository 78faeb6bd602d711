"""``mocaprec serve``, ``listen``, ``replay`` and ``demo`` as a user runs them: processes, signals, loopback."""

from __future__ import annotations

import asyncio
import json
import signal
import subprocess
import sys
import threading
import time

import pytest

from mocaprec.cli import main
from mocaprec.cli.demo import run_demo
from mocaprec.cli.live import format_stats

from conftest import free_port, until_sync

MOCAPREC = [sys.executable, "-m", "mocaprec"]


def start(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [*MOCAPREC, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def ready_line(proc: subprocess.Popen, stream: str = "stdout", timeout: float = 60) -> str:
    """The first line a process prints (it says where it listens)."""
    pipe = getattr(proc, stream)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = pipe.readline()
        if line:
            return line
        if proc.poll() is not None:
            raise AssertionError(f"exited with {proc.returncode}: {proc.stderr.read()}")
    raise AssertionError("no ready line")


def stop(proc: subprocess.Popen) -> tuple[str, str]:
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    return out, err


def live_session(
    listen_args: list[str], serve_args: list[str], ready: str, *, matches: bool = False
) -> tuple[str, str, list[dict]]:
    """listen, then serve, then replay a run into serve over OSC; SIGTERM both.

    serve is stopped once listen has printed the run's ``run`` label (and a match, with
    ``matches``), listen once it has printed the ``lost`` that serve's shutdown says.
    Returns serve's first line, serve's output and listen's JSON documents.
    """
    listen = start("listen", *listen_args, "--json")
    assert ready in ready_line(listen, "stderr")
    docs: list[dict] = []
    reader = threading.Thread(
        target=lambda: docs.extend(json.loads(x) for x in iter(listen.stdout.readline, ""))
    )
    reader.start()

    def heard(kind: str, key: str, value: str) -> bool:
        return any(d["kind"] == kind and d.get(key) == value for d in list(docs))

    def answered() -> bool:
        return heard("label", "label", "run") and (not matches or heard("match", "kind", "match"))

    serve = start("serve", "--osc-in", "127.0.0.1:0", *serve_args)
    try:
        line = ready_line(serve)
        port_in = int(line.split("OSC on 127.0.0.1:")[1].split()[0].rstrip(","))
        to = f"127.0.0.1:{port_in}"
        assert main(["replay", "sample:run-2", "--osc", to, "--speed", "4", "--quiet"]) == 0
        until_sync(answered, 60, "listen printing the run's label")
    finally:
        out, _ = stop(serve)
    try:
        until_sync(lambda: heard("state", "state", "lost"), 30, "listen printing the lost")
    finally:
        listen.send_signal(signal.SIGTERM)
        reader.join(30)
        _, err = listen.communicate(timeout=30)  # the pipes read to their end and closed
        assert listen.returncode == 0, err
    return line, out, docs


def test_serve_and_listen_over_osc_then_sigterm(capsys):
    port_out = free_port()
    line, out, docs = live_session(
        ["--osc", f"127.0.0.1:{port_out}"],
        ["--osc-out", f"127.0.0.1:{port_out}", "--stats", "1"],
        "OSC on 127.0.0.1",
    )
    assert "rules only" in line
    assert "run-2" in out and "stopped" in out and "frames" in out  # stats table and events
    labels = [d["label"] for d in docs if d["kind"] == "label" and d["performer"] == "run-2"]
    assert labels and labels[-1] == "run"
    states = [d["state"] for d in docs if d["kind"] == "state"]
    assert states[0] == "active" and states[-1] == "lost"  # the shutdown closed the session
    capsys.readouterr()


def test_serve_over_mqtt_listen_over_mqtt(mqtt_broker):
    from mocaprec.cli.demo import demo_library_path

    line, _, docs = live_session(
        ["--mqtt", mqtt_broker.url, "--performer", "run-2", "--seconds", "60"],
        ["--library", str(demo_library_path()), "--mqtt", mqtt_broker.url, "--osc-out", "none"],
        "subscribed",
        matches=True,
    )
    assert "304 clips" in line
    assert {d["performer"] for d in docs} == {"run-2"}
    assert [d["label"] for d in docs if d["kind"] == "label"][-1] == "run"
    knn = [d["knn"]["label"] for d in docs if d["kind"] == "match"]
    assert knn and knn.count("run") / len(knn) >= 0.5
    assert [d["state"] for d in docs if d["kind"] == "state"][-1] == "lost"


def test_serve_says_clearly_when_it_cannot_start(capsys, mqtt_broker):
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        assert main(["serve", "--osc-in", f"127.0.0.1:{port}", "--duration", "1"]) == 1
    assert f"cannot listen for OSC on 127.0.0.1:{port}" in capsys.readouterr().err
    assert main(["serve", "--mqtt", f"mqtt://127.0.0.1:{free_port()}", "--duration", "1"]) == 1
    assert "cannot reach the MQTT broker" in capsys.readouterr().err
    assert main(["serve", "--library", "nowhere.lib", "--duration", "1"]) == 1
    assert "nowhere.lib" in capsys.readouterr().err


@pytest.mark.slow
def test_the_demo_recognizes_what_it_played():
    result = asyncio.run(run_demo(speed=4, out=lambda line: None))
    seen = {s.name: s for s in result.segments}
    assert list(seen) == ["walk", "run", "run-2", "wave-both-hands"]
    for s in result.segments:
        assert s.top(s.knn) == s.expected, (s.name, dict(s.knn))
    assert seen["walk"].top(seen["walk"].labels) == "walk"
    assert seen["run-2"].top(seen["run-2"].labels) == "run"
    assert any("rules   run" in line for line in result.lines)
    assert "played" in "\n".join(result.lines)


@pytest.mark.parametrize(
    "bad",
    [
        ["serve", "--units", "furlongs"],
        ["replay", "sample:run", "--units", "furlongs"],
    ],
)
def test_bad_options_are_one_line_errors(bad, capsys):
    assert main(bad) == 1
    err = capsys.readouterr().err
    assert err.startswith("mocaprec: error:") and len(err.strip().splitlines()) == 1


def test_the_stats_table_shows_held_and_dropped_frames():
    snap = {
        "performers": {
            "cam": {"frames_in": 900, "dropped_queue": 2, "lost_joint": 5, "held": 40,
                    "duplicate": 1, "out_of_order": 0, "resets": 1, "labels": 3, "queries": 7,
                    "queries_skipped": 0, "query_ms": {}},
        },
        "malformed": {},
    }  # fmt: skip
    header, row = format_stats(snap).splitlines()[:2]
    assert header.split()[:6] == ["performer", "frames", "dropped", "order", "held", "resets"]
    assert row.split()[:6] == ["cam", "900", "7", "1", "40", "1"]


def test_serve_takes_how_long_a_lost_joint_is_held():
    from mocaprec.cli import build_parser
    from mocaprec.cli.live import session_settings

    assert session_settings(build_parser().parse_args(["serve"])).hold == 1.0
    assert session_settings(build_parser().parse_args(["serve", "--hold", "0.25"])).hold == 0.25


def test_serve_reads_frames_as_sent_only_when_told():
    from mocaprec.cli import build_parser
    from mocaprec.cli.live import session_settings

    def settings(*argv):
        return session_settings(build_parser().parse_args(["serve", *argv]))

    assert settings().as_sent is False and settings().up is None
    assert settings("--as-sent").as_sent is True and settings("--up", "+z").up == "+z"
