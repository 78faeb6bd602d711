"""Hostile input, third round: listeners that never freeze, bounded memory where input
enters, no terminal injection, the index checked against its library, one writer at a
time, bounded CLI numbers, no cheap lockout.

Each test was checked to fail (or hang, bounded by its timeout) on the commit before its fix.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
import subprocess
import uuid

import aiomqtt
import pytest
from test_cli_stream import ready_line, start

from mocaprec.engine.printable import printable
from mocaprec.stream import wire
from mocaprec.stream.documents import checked_document, mqtt_document, osc_documents

from conftest import until

pytestmark = pytest.mark.timeout(120)


def osc_message(address: str, tags: str, *args) -> bytes:
    """An OSC message built by hand, so that its type tags can be any."""
    from pythonosc.osc_message_builder import OscMessageBuilder

    b = OscMessageBuilder(address)
    for tag, arg in zip(tags, args, strict=True):
        b.add_arg(arg, tag)
    return b.build().dgram


def good_label(performer: str, k: int, prefix: str = "recog/v1") -> bytes:
    return osc_message(f"/{prefix}/{performer}/label", "sf", f"walk{k}", 0.5)


# --- the documents a listener takes ------------------------------------------------------------


@pytest.mark.parametrize(
    "doc",
    [
        {"performer": "a", "kind": "label"},
        {"performer": "a", "kind": "label", "label": "walk", "confidence": "high"},
        {"performer": "a", "kind": "label", "label": "walk", "confidence": float("nan")},
        {"performer": "a", "kind": "label", "label": 5, "confidence": 0.5},
        {"performer": "a", "kind": "label", "label": "w" * 5000, "confidence": 0.5},
        {"performer": "a\x1b[2J", "kind": "label", "label": "walk", "confidence": 0.5},
        {"performer": "a", "kind": "match", "knn": {"label": "x", "confidence": 1}, "matches": 5},
        {"performer": "a", "kind": "match", "knn": [], "matches": []},
        {
            "performer": "a",
            "kind": "match",
            "knn": {"label": "x", "confidence": 1},
            "matches": [{"clip": "c", "label": "l"}],
        },
        {"performer": "a", "kind": "keyspace", "joint": "head", "t": 0.0, "frame": 1},
        {"performer": "a", "kind": "keyspace", "joint": "head", "code": True, "frame": 1},
        {"performer": "a", "kind": "state", "state": None},
        {"performer": "a", "kind": "what"},
        [1, 2],
    ],
)
def test_documents_of_another_shape_are_refused(doc):
    with pytest.raises(wire.WireError):
        checked_document(doc)


def test_a_good_document_of_each_kind_passes_with_keys_added():
    docs = [
        {"performer": "a", "kind": "label", "label": "walk", "confidence": 1, "t": None},
        {"performer": "a", "kind": "state", "state": "active", "new": [1]},
        {"performer": "a", "kind": "keyspace", "joint": "head", "code": 3, "t": 1.5, "frame": 2},
        {
            "performer": "a",
            "kind": "match",
            "knn": {"label": "x", "confidence": 0.5},
            "matches": [{"clip": "c", "label": "l", "distance": 0.1, "source": "f"}],
            "t": 2.0,
            "stats": {},
        },
    ]
    for doc in docs:
        assert checked_document(doc) is doc


@pytest.mark.parametrize(
    "payload",
    [b"\xff\xfe", b"{}", b"[1]", b"{" * 100_000, b'{"label": "x", "confidence": "0.9"}'],
)
def test_mqtt_payloads_that_are_not_events_are_wire_errors(payload):
    with pytest.raises(wire.WireError):
        mqtt_document("recog/v1/x/label", payload)
    with pytest.raises(wire.WireError):
        mqtt_document("recog/v1/x/state", b"\xff\xfe")


def test_osc_labels_of_other_type_tags_are_wire_errors():
    for tags, args in (("ss", ("walk", "high")), ("i", (3,)), ("s", ("walk",))):
        with pytest.raises(wire.WireError):
            osc_documents(osc_message("/recog/v1/x/label", tags, *args))
    (doc,) = osc_documents(good_label("x", 1))
    assert doc["label"] == "walk1"


def test_printable_escapes_controls_and_cuts_long_text():
    assert printable("bob\x1b]0;owned\x07\r\n") == "bob\\x1b]0;owned\\x07\\x0d\\x0a"
    assert printable("a\u202eb") == "a\\u202eb"
    assert printable("x\\x1b") == "x\\\\x1b"  # an escape cannot be faked
    assert printable("n" * 20_000) == "n" * 64 + "… (20000 chars)"
    assert printable("walk-turn-left") == "walk-turn-left"


# --- listen: one bad message never silences it ------------------------------------------------


def send_udp(port: int, datagrams: list[bytes]) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        for d in datagrams:
            tx.sendto(d, ("127.0.0.1", port))


def listen_osc(*args: str) -> tuple[subprocess.Popen, int]:
    proc = start("listen", "--osc", "127.0.0.1:0", *args)
    line = ready_line(proc, "stderr")
    return proc, int(line.rsplit(":", 1)[1])


def said_lines(proc, text: str, count: int) -> str:
    """What ``proc`` writes to stderr up to its ``count``-th line holding ``text`` (read as
    it comes: the test goes on once the process has said it, however busy the machine)."""
    lines: list[str] = []
    while sum(text in line for line in lines) < count:
        line = proc.stderr.readline()
        if not line:
            pytest.fail(f"{count} lines of {text!r} expected, the process ended: {lines}")
        lines.append(line)
    return "".join(lines)


@pytest.mark.parametrize("json_mode", [False, True])
def test_listen_over_osc_skips_bad_datagrams_and_prints_the_next_good_ones(json_mode):
    """One `,ss` label datagram killed the reader (nothing printed after it, the error only
    at SIGTERM); a `,i` label printed a traceback per datagram; ESC and BEL reached the
    terminal raw."""
    proc, port = listen_osc("--count", "10", "--seconds", "30", *(["--json"] * json_mode))
    bad = [
        osc_message("/recog/v1/evil/label", "ss", "walk", "high"),
        osc_message("/recog/v1/evil/label", "i", 3),
        osc_message("/recog/v1/evil/knn", "ss", "walk", "x"),
        osc_message("/recog/v1/evil/state", "i", 1),
        b"\xff\xfe garbage",
    ]
    send_udp(port, bad)
    said = said_lines(proc, "ignored a datagram", len(bad))  # the bad ones read first
    title = osc_message("/recog/v1/good/label", "sf", "walk\x1b]0;owned\x07\x1b[2J", 0.5)
    send_udp(port, [title] + [good_label("good", k) for k in range(9)])
    out, err = proc.communicate(timeout=30)
    err = said + err
    assert proc.returncode == 0, err
    lines = out.splitlines()
    assert len(lines) == 10, (out, err)
    assert "\x1b" not in out and "\x07" not in out and "\x1b" not in err
    assert "Traceback" not in err
    assert err.count("ignored a datagram") == len(bad), err
    if json_mode:
        assert json.loads(lines[0])["label"] == "walk\x1b]0;owned\x07\x1b[2J"  # JSON escapes it
        assert [json.loads(x)["label"] for x in lines[1:]] == [f"walk{k}" for k in range(9)]
    else:
        assert "walk\\x1b]0;owned\\x07\\x1b[2J" in lines[0]
        assert all(f"walk{k}" in lines[k + 1] for k in range(9))


@pytest.mark.parametrize("json_mode", [False, True])
def test_listen_over_mqtt_skips_bad_retained_messages_and_prints_the_next_good_ones(
    mqtt_broker, json_mode
):
    """A retained non-UTF-8 state (or `{}` on a label topic, a string confidence, `matches:
    5`, a keyspace without a code): before, the reader died and 0 of 10 later labels were
    printed."""
    prefix = f"hostile{uuid.uuid4().hex[:8]}"

    async def plant() -> None:
        async with aiomqtt.Client(mqtt_broker.host, mqtt_broker.port) as c:
            for topic, payload in (
                ("x/state", b"\xff\xfe"),
                ("y/label", b"{}"),
                ("z/label", b'{"label": "walk", "confidence": "0.9", "t": 1.0}'),
                ("w/match", b'{"knn": {"label": "walk", "confidence": 1}, "matches": 5}'),
                ("v/keyspace", b'{"joint": "head", "t": 0.0, "frame": 1}'),
                ("u/label", b"[" * 50_000),
            ):
                await c.publish(f"{prefix}/{topic}", payload, qos=1, retain=True)

    async def good() -> None:
        async with aiomqtt.Client(mqtt_broker.host, mqtt_broker.port) as c:
            for k in range(10):
                doc = {"label": f"walk{k}\x1b[2J", "confidence": 0.5, "t": float(k)}
                await c.publish(f"{prefix}/good/label", json.dumps(doc).encode(), qos=1)

    async def clear() -> None:
        async with aiomqtt.Client(mqtt_broker.host, mqtt_broker.port) as c:
            for who in "xyzwvu":
                for kind in ("state", "label", "match", "keyspace"):
                    await c.publish(f"{prefix}/{who}/{kind}", b"", qos=1, retain=True)

    asyncio.run(plant())
    try:
        args = ["--mqtt", mqtt_broker.url, "--prefix", prefix, "--count", "10"]
        proc = start("listen", *args, "--seconds", "30", *(["--json"] * json_mode))
        ready_line(proc, "stderr")
        said = said_lines(proc, "ignored a message", 6)  # the retained ones read
        asyncio.run(good())
        out, err = proc.communicate(timeout=40)
        err = said + err
    finally:
        asyncio.run(clear())
    assert proc.returncode == 0, err
    lines = out.splitlines()
    assert len(lines) == 10, (out, err)
    assert "\x1b" not in out and "Traceback" not in err
    assert err.count("ignored a message") == 6, err
    if json_mode:
        assert [json.loads(x)["label"] for x in lines] == [f"walk{k}\x1b[2J" for k in range(10)]
    else:
        assert all(f"walk{k}\\x1b[2J" in lines[k] for k in range(10))


# --- files: a gzip bomb costs time, not memory -------------------------------------------------


def gzip_bomb(path, mebibytes: int, members: int = 1) -> None:
    """``mebibytes`` of zeros in each of ``members`` gzip members (1 GiB: about 1 MB)."""
    import zlib

    zeros = bytes(1 << 20)
    with open(path, "wb") as f:
        for _ in range(members):
            c = zlib.compressobj(9, zlib.DEFLATED, 31)
            for _ in range(mebibytes):
                f.write(c.compress(zeros))
            f.write(c.flush())


#: a command's peak memory in kB, printed last on stderr: VmHWM, this process's own since its
#: exec (ru_maxrss also counts the pages of the forked parent, pytest's, before the exec)
PEAK = (
    "import sys; from mocaprec.cli import main; code = main(sys.argv[1:]);"
    "hwm = [x for x in open('/proc/self/status') if x.startswith('VmHWM')][0].split()[1];"
    "print(hwm, file=sys.stderr); sys.exit(code)"
)


@pytest.mark.timeout(300)
def test_a_gzip_bomb_is_refused_before_it_is_inflated_whole(tmp_path):
    """1 GiB of zeros in a 1 MB .bvh.gz: one clear error, after a 2.2 GB peak, in inspect,
    label and a library build of its folder alike."""
    import sys

    from mocaprec.engine.bvh import MAX_BVH_BYTES
    from mocaprec.engine.samples import sample_path

    folder = tmp_path / "clips"
    folder.mkdir()
    gzip_bomb(folder / "bomb.bvh.gz", 1024)
    gzip_bomb(folder / "bombs.bvh.gz", 100, members=3)  # each member under the cap
    (folder / "walk.bvh.gz").write_bytes(sample_path("walk").read_bytes())
    assert (folder / "bomb.bvh.gz").stat().st_size < 2 << 20
    cap = f"more than {MAX_BVH_BYTES >> 20} MiB"
    for bomb in ("bomb.bvh.gz", "bombs.bvh.gz"):
        for cmd in (["inspect"], ["label"]):
            r = subprocess.run([sys.executable, "-c", PEAK, *cmd, str(folder / bomb)],
                               capture_output=True, text=True, timeout=120)  # fmt: skip
            assert r.returncode != 0 and "Traceback" not in r.stderr, r.stderr[-2000:]
            errors = [x for x in r.stderr.splitlines() if x.startswith("mocaprec: error:")]
            assert len(errors) == 1 and bomb in errors[0] and cap in errors[0], r.stderr
            peak_mb = int(r.stderr.strip().splitlines()[-1]) / 1024
            assert peak_mb < 300, (cmd, bomb, peak_mb)  # the interpreter and numba: about 150
    build = ["library", "build", str(folder), "-o", str(tmp_path / "x.lib"), "--no-train"]
    r = subprocess.run([sys.executable, "-c", PEAK, *build], capture_output=True, text=True,
                       timeout=200)  # fmt: skip
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert "bomb.bvh.gz" in r.stdout + r.stderr and cap in r.stdout + r.stderr
    assert int(r.stderr.strip().splitlines()[-1]) / 1024 < 300


# --- names reach terminals and logs escaped ---------------------------------------------------


async def test_a_forged_log_line_or_a_huge_name_is_escaped_and_cut(caplog):
    """serve's malformed-packet warning printed the sender's address raw: an embedded
    newline forged a log line of its own, and a 20 KB name made a 20 KB line."""
    import logging

    from test_hostile import GOOD_FRAMES, assert_cadence, beside, looped
    from test_hostile import walk as walk_fixture

    frames = looped(walk_fixture.__wrapped__(), GOOD_FRAMES)
    forged = "/evil\nmocaprec: FORGED LINE"  # not under the prefix: said as it came
    huge = "/mocap/v1/" + "n" * 20_000 + "/frame"

    async def attack(svc, clock) -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            tx.sendto(osc_message(forged, "di", 0.0, 0), ("127.0.0.1", svc.osc_port))
            then = clock.now() + 1.1  # one log line a second per reason: the next a second on
            await until(lambda: clock.now() >= then, what="1.1 s of the stream")
            tx.sendto(osc_message(huge, "di", 0.0, 0), ("127.0.0.1", svc.osc_port))

    with caplog.at_level(logging.WARNING, logger="mocaprec"):
        run = await beside(attack, frames)
    lines = [r.getMessage() for r in caplog.records if "malformed" in r.getMessage()]
    assert len(lines) >= 2, lines
    assert all("\n" not in x and len(x) < 600 for x in lines), [x[:100] for x in lines]
    assert any("evil\\x0amocaprec: FORGED" in x for x in lines), lines
    assert any("(20" in x and "chars)" in x for x in lines), [x[-60:] for x in lines]
    assert_cadence(run, frames)


def test_library_build_refuses_labels_with_control_characters(tmp_path):
    """Labels with escape sequences were stored, and `library info` printed them raw."""
    import gzip

    from test_hostile import run_cli

    from mocaprec.engine.samples import sample_path

    take = tmp_path / "walk.bvh"
    take.write_bytes(gzip.decompress(sample_path("walk").read_bytes()))
    for label in ("walk\x1b[2J", "w" * 65, "two  spaces", ""):
        csv = tmp_path / "labels.csv"
        csv.write_text(f"path,content\nwalk.bvh,{label}\n")
        r = run_cli(
            "library", "build", str(take), "--labels", str(csv), "-o", str(tmp_path / "x.lib")
        )
        assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
        (line,) = r.stderr.strip().splitlines()
        assert "\x1b" not in line and f"{csv}:2" in line, line
    assert not (tmp_path / "x.lib").exists()


# --- the index checked against its library ---------------------------------------------------


def _rewrite_index(path, labels=None, **changes) -> None:
    import numpy as np

    with np.load(path) as npz:
        arrays = {k: npz[k] for k in npz.files}
    header = json.loads(arrays["header"].tobytes()) | changes
    if labels is not None:
        arrays["labels"] = labels
    arrays["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def test_an_index_that_does_not_match_its_library_is_left_out_in_one_line(
    small_library, tmp_path, caplog
):
    """An index with fewer labels than faiss vectors (its header's count edited to match)
    crashed `serve --mode indexed` in the query worker's warm-up with an IndexError; labels
    all negative, or candidates or probes of 1e15, gave empty or degenerate candidates
    without a word."""
    import logging
    import shutil

    import numpy as np

    from mocaprec.engine.index import build_index, index_files, open_library
    from mocaprec.engine.retrieval import query

    path, lib = small_library
    mine = tmp_path / "lib.npz"
    shutil.copy(path, mine)
    index = build_index(lib)
    main_file, _ = index_files(mine)
    n = len(index.labels)
    settings = json.loads(np.load(main_file := index.save(mine))["header"].tobytes())["settings"]
    crafted = [
        {"labels": index.labels[: n // 2].copy(), "vectors": n // 2},
        {"labels": np.full(n, -1, dtype=np.int64)},
        {"labels": np.full(n, -7, dtype=np.int64)},
        {"settings": settings | {"candidates": 10**15}},
        {"settings": settings | {"probes": 10**15}},
    ]
    doc = [lib.sequence(j, 3) for j in range(16)]
    for change in crafted:
        index.save(mine)
        _rewrite_index(main_file, **change)
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="mocaprec.index"):
            opened = open_library(mine)
        assert "index" not in opened.cache, change.keys()
        (line,) = [r.getMessage() for r in caplog.records]
        assert "corrupt index" in line and "searching without it" in line, line
        assert query(opened, doc).matches  # the library's other searches work


# --- one writer of a library at a time ---------------------------------------------------------


@pytest.mark.timeout(300)
def test_two_library_adds_at_once_keep_both_writers_takes(tmp_path, data_dir):
    """Two `library add` at once each exited 0, and one writer's takes were lost (the index
    left was the other's)."""
    import sys

    from mocaprec.engine.library import clip_id, load_library

    from conftest import clips

    walks, runs, idles = clips("walk", n=4), clips("run", n=4), clips("raise-left-hand", n=2)
    lib = tmp_path / "x.lib"
    cli = [sys.executable, "-m", "mocaprec", "library"]
    built = subprocess.run([*cli, "build", *map(str, walks[:2] + idles), "-o", str(lib),
                            "--label-from", "json", "--no-train"],
                           capture_output=True, text=True, timeout=120)  # fmt: skip
    assert built.returncode == 0, built.stderr
    assert (
        subprocess.run([*cli, "index", str(lib)], capture_output=True, timeout=120).returncode == 0
    )
    adds = [
        subprocess.Popen(
            [*cli, "add", str(lib), *map(str, more), "--label-from", "json"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for more in (walks[2:], runs)
    ]
    results = [p.communicate(timeout=200) for p in adds]
    assert [p.returncode for p in adds] == [0, 0], results
    assert sum("being written by another mocaprec: waiting" in err for _, err in results) <= 1
    got = load_library(lib)
    sources = {clip_id(s) for s in got.clips.names["sources"]}
    assert sources == {clip_id(p) for p in walks + runs + idles}, sources
    from mocaprec.engine.index import load_index

    assert len(load_index(lib, got).labels) == len(got)  # the index is the last writer's: all


def test_a_library_that_cannot_be_written_is_one_line(tmp_path, data_dir):
    """`library add` onto an immutable file printed a PermissionError traceback."""
    import shutil

    from test_hostile import one_error_line, run_cli

    from conftest import clips

    lib = tmp_path / "x.lib"
    r = run_cli("library", "build", *map(str, clips("walk", n=2)), "-o", str(lib),
                "--label-from", "json", "--no-train")  # fmt: skip
    assert r.returncode == 0, r.stderr
    if shutil.which("chattr") is None or subprocess.run(["chattr", "+i", str(lib)]).returncode:
        pytest.skip("no chattr +i on this file system")
    try:
        r = run_cli(
            "library", "add", str(lib), *map(str, clips("run", n=1)), "--label-from", "json"
        )
    finally:
        subprocess.run(["chattr", "-i", str(lib)])
    assert r.returncode == 1
    line = one_error_line(r)
    assert line.startswith(f"mocaprec: error: {lib}: cannot write"), line


# --- every numeric option bounded by one validator --------------------------------------------


def _subparsers(parser):
    import argparse

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield name, sub
                for deeper, subsub in _subparsers(sub):
                    yield f"{name} {deeper}", subsub


def test_every_numeric_option_is_bounded_and_says_its_range(capsys):
    """`serve --window 1e308`, `--fps 1e308`, `replay --fps inf`, `library build --segment
    inf` were tracebacks; `serve --stats -1` printed 51k lines in 3 s, `--duration 0` ran
    for ever, `listen --seconds -1` exited at once with status 0."""
    from mocaprec.cli import build_parser
    from mocaprec.cli.options import Number

    numeric = 0
    for name, sub in _subparsers(build_parser()):
        for action in sub._actions:
            if action.type in (float, int) and not action.choices:
                pytest.fail(f"{name} {action.option_strings}: a number with no bounds")
            if not isinstance(action.type, Number):
                continue
            numeric += 1
            assert f"(from {action.type.range})" in action.help, (name, action.help)
            for bad in ("inf", "-inf", "nan", "1e308", "-1e308", str(action.type.high * 2 + 1)):
                with pytest.raises(SystemExit) as exit_:
                    sub.parse_args([*_required(sub), f"{action.option_strings[0]}={bad}"])
                assert exit_.value.code == 2
                err = capsys.readouterr().err
                assert "expected a" in err and "Traceback" not in err, (name, bad, err)
    assert numeric >= 30


def _required(parser) -> list[str]:
    """Values for a subcommand's positional and required arguments, so it parses."""
    out: list[str] = []
    for action in parser._actions:
        if (
            not action.option_strings
            and action.nargs not in (0, "?", "*")
            and action.dest != "help"
        ):
            out.append("x")
        elif action.required:
            out += [action.option_strings[0], next(iter(action.choices or ["1"]))]
    return out


# --- MQTT packets too large are never held ------------------------------------------------------


def _listen_peak(broker, prefix: str, version: int, big: int) -> tuple[list[str], str, float]:
    """`listen` at ``broker`` (MQTT ``version``) sent a QoS-1 label of ``big`` bytes, then 5
    good ones: its lines, its stderr, and its peak memory in MB."""
    import sys

    args = ["listen", "--mqtt", broker.url, "--mqtt-version", str(version), "--prefix", prefix,
            "--count", "5", "--seconds", "60"]  # fmt: skip
    proc = subprocess.Popen([sys.executable, "-c", PEAK, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    ready_line(proc, "stderr")

    async def publish() -> None:
        async with aiomqtt.Client(broker.host, broker.port, timeout=60) as c:
            if big:
                await c.publish(f"{prefix}/evil/label", b"x" * big, qos=1, timeout=60)
            for k in range(5):
                doc = {"label": f"walk{k}", "confidence": 0.5, "t": float(k)}
                await c.publish(f"{prefix}/good/label", json.dumps(doc).encode(), qos=1)

    asyncio.run(publish())
    out, err = proc.communicate(timeout=90)
    assert proc.returncode == 0, err
    return out.splitlines(), err, int(err.strip().splitlines()[-1]) / 1024


@pytest.mark.timeout(300)
@pytest.mark.parametrize("version", [4, 5])
def test_a_huge_mqtt_message_never_grows_a_listener(mqtt_broker, version):
    """One 200 MB message took `listen` from 105 to 696 MB: paho read every packet whole.
    Over MQTT 5 the broker is told the largest packet the listener takes; over 3.1.1 the
    listener reads past it a chunk at a time."""
    if mqtt_broker.kind != "mosquitto" and version == 5:
        pytest.skip("the in-process broker speaks MQTT 3.1.1 only")
    prefix = f"big{uuid.uuid4().hex[:8]}"
    _, _, clean = _listen_peak(mqtt_broker, prefix, version, 0)
    lines, err, peak = _listen_peak(mqtt_broker, prefix, version, 100 << 20)
    assert [x.split()[4] for x in lines] == [f"walk{k}" for k in range(5)], (lines, err)
    assert peak - clean < 20, (peak, clean)
    if version == 4:
        assert "ignored a packet of 1048576" in err, err


# --- retained ghosts never crowd out live events -----------------------------------------------


@pytest.mark.slow  # end to end on the wall clock: the answers are paced in real time
@pytest.mark.timeout(300)
async def test_retained_ghosts_do_not_hold_up_the_live_performer(mqtt_broker):
    """20,000 retained `<prefix>/ghostN/state = active` before `serve` started: its answers
    (a retained `lost` for up to 8,192, their clearing 60 s later) queued ahead of the real
    events, and the good performer's first MQTT event came 48.6 s after the start."""
    from test_hostile import GOOD, GOOD_FRAMES, looped, send_good
    from test_hostile import walk as walk_fixture
    from test_service import TIMEOUT

    from mocaprec.stream import mqtt as mqtt_module
    from mocaprec.stream.service import Service, ServiceSettings

    prefix = f"ghosts{uuid.uuid4().hex[:8]}"
    ghosts = 20_000
    async with aiomqtt.Client(
        mqtt_broker.host, mqtt_broker.port, max_queued_outgoing_messages=None
    ) as c:
        for k in range(ghosts):
            await c.publish(f"{prefix}/ghost{k}/state", b"active", qos=0, retain=True)
            if k % 500 == 0:
                await asyncio.sleep(0)
        await c.publish(f"{prefix}/ghost-last/state", b"active", qos=1, retain=True)
    frames = looped(walk_fixture.__wrapped__(), GOOD_FRAMES)
    first: list[float] = []
    settings = ServiceSettings(osc_in=("127.0.0.1", 0), osc_out=None, mqtt=mqtt_broker.url,
                               mqtt_out=prefix)  # fmt: skip
    loop = asyncio.get_running_loop()
    async with aiomqtt.Client(mqtt_broker.host, mqtt_broker.port) as sub:
        await sub.subscribe(f"{prefix}/{GOOD}/#", qos=1)
        links: list = []  # the service's MQTT link, once it runs
        ghosts_said: list[int] = []  # ghosts' answers published before the good one's first event

        async def watch() -> None:
            async for m in sub.messages:
                if not m.retain and not first:
                    first.append(loop.time())
                    ghosts_said.append(links[0].chores_published if links else -1)

        watcher = asyncio.create_task(watch())
        started = loop.time()
        try:
            async with Service(None, settings) as svc:
                links.append(svc.mqtt)
                await asyncio.wait_for(svc.mqtt.connected.wait(), TIMEOUT)
                await send_good(svc.osc_port, frames, None)  # paced on the wall clock
                await asyncio.sleep(2.0)
                link = svc.mqtt
                snap = svc.snapshot()
        finally:
            watcher.cancel()
    # the good performer's events first: the ghosts' answers go while none waits, paced
    assert first and 0 <= ghosts_said[0] < 1000, (ghosts_said, first[0] - started)
    assert 1000 < link.stale_read <= mqtt_module.STALE_MAX  # bounded in count and time
    assert link.chores_published > 0  # ghosts said lost, paced, after the live events
    assert snap["mqtt"]["inbox_dropped"] == 0 and snap["mqtt"]["publish_dropped"] == 0, snap["mqtt"]
    assert snap["performers"][GOOD]["frames_in"] == GOOD_FRAMES


# --- no cheap lockout, no cheap resets ----------------------------------------------------------


async def test_names_sending_a_frame_a_second_do_not_lock_a_newcomer_out():
    """255 names at a frame a second each held the 256-performer cap, and a new real performer
    was refused for as long as they went on (40 s measured)."""
    from test_hostile import GOOD_FRAMES, assert_cadence, beside, looped
    from test_hostile import walk as walk_fixture

    walk = walk_fixture.__wrapped__()
    frames = looped(walk, GOOD_FRAMES)
    cap = 32

    async def attack(svc, clock) -> None:
        newcomer = None
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for k in range(3):  # a frame a second of the service's clock, each name
                for n in range(cap - 1):  # the cap, with the good performer
                    tx.sendto(
                        wire.encode_frame(f"idle{n}", k, k, walk[0]), ("127.0.0.1", svc.osc_port)
                    )
                if newcomer is None:
                    await until(lambda: clock.now() >= 0.3, what="0.3 s of the stream")
                    newcomer = asyncio.create_task(
                        _stream(svc.osc_port, "newcomer", walk, 40, clock)
                    )
                if k < 2:
                    await until(lambda k=k: clock.now() >= k + 1, what=f"{k + 1} s of the stream")
        await newcomer

    run = await beside(attack, frames, max_performers=cap)
    came = run.snap["performers"]["newcomer"]
    assert came["frames_in"] >= 20, came  # of 40 (1.3 s): in once the quietest is 0.5 s silent
    assert run.snap["evicted"] >= 1
    assert_cadence(run, frames)


async def _stream(port: int, name: str, walk, n: int, clock, fps: float = 30.0) -> None:
    """``n`` frames of ``name`` at ``fps`` on ``clock`` (stepped by the good performer)."""
    loop = asyncio.get_running_loop()
    transport, _ = await loop.create_datagram_endpoint(
        asyncio.DatagramProtocol, remote_addr=("127.0.0.1", port)
    )
    start = clock.now()
    try:
        for i in range(n):
            transport.sendto(wire.encode_frame(name, i / fps, i, walk[i % len(walk)]))
            then = start + (i + 1) / fps
            await until(lambda then=then: clock.now() >= then, what=f"{name}'s frame {i}")
    finally:
        transport.close()


def test_a_spoofed_clock_burst_resets_a_session_at_most_twice():
    """A sender spoofing a live performer's name with a clock 10^6 s ahead every 1.5 s reset
    its features 38 times in 30 s (its events -25 %)."""
    from test_hostile import expected, kinds, looped
    from test_hostile import walk as walk_fixture

    from mocaprec.engine.session import Session, SessionSettings

    frames = looped(walk_fixture.__wrapped__(), 900)  # 30 s at 30 fps
    s = Session("good", SessionSettings())
    out = []
    for i, joints in enumerate(frames):
        out += s.push(i / 30, i, joints)
        if i % 45 == 44:  # every 1.5 s, a burst of 3 frames going on from each other
            for k in range(3):
                out += s.push(1e6 + i / 30 + k / 30, i, joints)
    labels, windows = kinds(out)
    clean_labels, clean_windows = expected(frames)
    assert s.counts["resets"] <= 2, s.counts
    assert len(windows) >= 0.9 * clean_windows, (len(windows), clean_windows)
    assert len(labels) >= 0.9 * clean_labels


def test_a_clock_that_moves_twice_is_still_followed():
    """A sender restarted twice (its clock from 0 each time) is followed each time."""
    from test_hostile import looped
    from test_hostile import walk as walk_fixture

    from mocaprec.engine.session import REANCHOR, Session, SessionSettings

    frames = looped(walk_fixture.__wrapped__(), 300)
    s = Session("good", SessionSettings())
    t = 0.0
    for restart in range(3):
        for i, joints in enumerate(frames):
            s.push(5000.0 * restart + i / 30, i, joints)
        t = s.counts["frames"]
    assert s.counts["resets"] == 2
    assert s.counts["glitch"] <= REANCHOR * 2 + 2 * REANCHOR  # the frames before each move
    assert t >= 3 * 300 - 20


# --- broker mistakes said as what they are -------------------------------------------------------


@pytest.fixture(scope="module")
def certificate_broker(tmp_path_factory):
    """mosquitto on a TLS listener that asks every client for a certificate."""
    import getpass
    import os

    from test_hostile import make_certificates

    from conftest import _wait_for_port, find_mosquitto, free_port

    exe = find_mosquitto()
    if exe is None:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail("CI=true but mosquitto is not installed")
        pytest.skip("needs mosquitto")
    folder = tmp_path_factory.mktemp("certificate-broker")
    ca, cert, key = make_certificates(folder)
    port = free_port()
    conf = folder / "mosquitto.conf"
    conf.write_text(
        f"user {getpass.getuser()}\nper_listener_settings false\nallow_anonymous true\n"
        f"persistence false\nlistener {port} 127.0.0.1\n"
        f"cafile {ca}\ncertfile {cert}\nkeyfile {key}\nrequire_certificate true\n"
    )
    proc = subprocess.Popen([exe, "-c", str(conf)], stderr=subprocess.DEVNULL)
    try:
        _wait_for_port(port)
        yield port, ca
    finally:
        proc.terminate()
        proc.communicate(timeout=10)


@pytest.mark.timeout(120)
def test_a_missing_client_certificate_or_a_plain_url_to_a_tls_port_is_said_at_once(
    certificate_broker,
):
    """A client certificate asked for and not given: the real cause printed raw, then an
    asyncio traceback and "Operation timed out" 6 to 22 s later; mqtt:// to a TLS port:
    "timed out"."""
    from test_hostile import run_cli

    port, ca = certificate_broker
    tls, plain = f"mqtts://127.0.0.1:{port}", f"mqtt://127.0.0.1:{port}"
    for cmd, words in (
        (["listen", "--mqtt", tls, "--mqtt-ca", str(ca), "--seconds", "30"], "client certificate"),
        (["serve", "--mqtt", tls, "--mqtt-ca", str(ca), "--osc-in", "none"], "client certificate"),
        (["listen", "--mqtt", plain, "--seconds", "30"], "a TLS port"),
        (["serve", "--mqtt", plain, "--osc-in", "none"], "a TLS port"),
    ):
        r = run_cli(*cmd, timeout=60)
        assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
        assert "timed out" not in r.stderr, r.stderr
        (line,) = r.stderr.strip().splitlines()
        assert line.startswith("mocaprec: error:") and words in line, line


# --- the trust page's ACL file, in a real mosquitto ----------------------------------------------


def _docs_block(page: str, marker: str) -> str:
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / page).read_text()
    after = text.split(f"<!-- {marker} -->", 1)[1]
    return after.split("```text\n", 1)[1].split("```", 1)[0]


@pytest.mark.timeout(180)
async def test_the_trust_page_s_acl_keeps_others_off_the_service_s_topics(tmp_path, walk_frames):
    """No page said who can publish what: a retained fake `recog/v1/good/label` from anyone,
    frames under a live performer's name from anyone. With the docs' ACL file: neither."""
    import getpass
    import os
    import shutil

    from test_service import TIMEOUT

    from mocaprec.stream.client import MqttSender
    from mocaprec.stream.mqtt import BrokerAddress
    from mocaprec.stream.service import Service, ServiceSettings

    from conftest import _wait_for_port, find_mosquitto, free_port

    exe, passwd = find_mosquitto(), shutil.which("mosquitto_passwd")
    if exe is None or passwd is None:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail("CI=true but mosquitto (and mosquitto_passwd) is not installed")
        pytest.skip("needs mosquitto and mosquitto_passwd")
    users = {"mocaprec": "svc-pw", "viewer": "view-pw", "alice": "alice-pw", "mallory": "m-pw"}
    for k, (user, password) in enumerate(users.items()):
        subprocess.run([passwd, "-b", *(["-c"] if k == 0 else []), str(tmp_path / "passwords"),
                        user, password], check=True)  # fmt: skip
    (tmp_path / "acl").write_text(_docs_block("trust.md", "acl-file"))
    port = free_port()
    (tmp_path / "mosquitto.conf").write_text(
        f"user {getpass.getuser()}\nper_listener_settings false\nallow_anonymous false\n"
        f"password_file {tmp_path / 'passwords'}\nacl_file {tmp_path / 'acl'}\n"
        f"persistence false\nlistener {port} 127.0.0.1\n"
    )
    broker = subprocess.Popen(
        [exe, "-c", str(tmp_path / "mosquitto.conf")], stderr=subprocess.DEVNULL
    )

    def url(user: str) -> BrokerAddress:
        return BrokerAddress.parse(f"mqtt://{user}:{users[user]}@127.0.0.1:{port}")

    try:
        _wait_for_port(port)
        settings = ServiceSettings(osc_in=None, osc_out=None, mqtt=url("mocaprec"))
        async with Service(None, settings) as svc:
            await asyncio.wait_for(svc.mqtt.connected.wait(), TIMEOUT)
            alice = await MqttSender(url("alice"), pytest.fail).open()
            mallory = await MqttSender(url("mallory"), pytest.fail).open()
            for i, joints in enumerate(walk_frames[:200]):
                await alice.frame("alice", i / 30, i, joints)
                await mallory.frame("alice", 1000 + i / 30, i, joints)  # under her name
                await mallory.frame("mallory-as-bob", i / 30, i, joints)  # not his own name
                await asyncio.sleep(0)
            await alice.close()
            await mallory.close()
            async with aiomqtt.Client("127.0.0.1", port, username="viewer",
                                      password=users["viewer"]) as viewer:  # fmt: skip
                fake = json.dumps({"label": "FAKE", "confidence": 1.0, "t": 0.0}).encode()
                await viewer.publish("recog/v1/alice/label", fake, qos=1, retain=True)
                await viewer.publish("recog/v1/ghost/state", b"active", qos=1, retain=True)
            await until(
                lambda: svc.snapshot()["performers"].get("alice", {}).get("frames_in") == 200
            )
            await svc.recognizer.settled()
            await until(lambda: not svc.mqtt.waiting, what="alice's events published")
            snap = svc.snapshot()
            got: dict[str, bytes] = {}
            async with aiomqtt.Client("127.0.0.1", port, username="viewer",
                                      password=users["viewer"]) as viewer:  # fmt: skip
                await viewer.subscribe("recog/v1/#", qos=1)
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(1.0):
                        async for m in viewer.messages:
                            if m.retain:
                                got[str(m.topic)] = bytes(m.payload)
    finally:
        broker.terminate()
        broker.communicate(timeout=10)
    assert snap["performers"]["alice"]["frames_in"] == 200  # mallory's under her name: none
    assert set(snap["performers"]) == {"alice"}
    assert json.loads(got["recog/v1/alice/label"])["label"] != "FAKE"
    assert "recog/v1/ghost/state" not in got
    assert got["recog/v1/alice/state"] == b"active"


@pytest.fixture(scope="module")
def walk_frames():
    from mocaprec.engine.clip import load_clip
    from mocaprec.engine.samples import sample_path

    return load_clip(sample_path("walk")).model_positions * 0.01
