"""Hostile and careless senders beside one good performer, against a real ``mocaprec serve``.

Run from the project root (needs mosquitto)::

    python benchmarks/bench_hostile.py      # table, and benchmarks/results/bench_hostile.json

Each row starts ``mocaprec serve`` (the demo library, its query worker in a
process, OSC in and out, MQTT through a local mosquitto), lets one good
performer stream a walk at 120 fps over OSC for ``--seconds`` while the
attack runs, then sends SIGTERM. Beside it, ``mocaprec listen --mqtt`` prints the good
performer's events as a user would read them. It reports the good performer's label and
match events against the clean row (the target: within 10 %), the lines the listener
printed of them (the same target), the seconds from the service's start to the good
performer's first MQTT event (target: under 5 s), its frames taken and dropped (from
``--stats``), the service's and the listener's resident memory before the attack and at
its end (target: growth under 50 MB; 20 MB for the 200 MB MQTT messages), and how long
SIGTERM took (target: under 2 s). Each row has a broker of its own.

``--soak S`` runs the garbage attack for S seconds instead (600: ten minutes) and samples
the service's memory every 10 s: the target is growth under 50 MB after the first minute.
``--files`` reads gzip bombs with ``mocaprec inspect`` (target: peak under 300 MB).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _live import Mosquitto  # noqa: E402
from _results import write_results  # noqa: E402

from mocaprec.cli.demo import demo_library_path  # noqa: E402
from mocaprec.engine.bvh import load_bvh  # noqa: E402
from mocaprec.engine.samples import sample_path  # noqa: E402
from mocaprec.replay.player import ReplaySettings, prepare  # noqa: E402
from mocaprec.stream import wire  # noqa: E402

FPS = 120.0
GOOD = "good"


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*"):
            with contextlib.suppress(OSError):
                kids = [int(c) for c in (task / "children").read_text().split()]
                out += kids
                todo += kids
    return out


class Listener(threading.Thread):
    """The service's OSC output: the good performer's label and match events."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.labels = 0
        self.matches = 0
        self.running = True

    def run(self) -> None:
        while self.running:
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            for performer, kind, _ in wire.decode_output(data):
                if performer == GOOD:
                    self.labels += kind == "label"
                    self.matches += kind == "knn"


class MqttWatch(threading.Thread):
    """When the good performer's first event came over MQTT (not a retained one)."""

    def __init__(self, broker: int) -> None:
        import paho.mqtt.client as mqtt

        super().__init__(daemon=True)
        self.first: float | None = None
        self.c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2)
        self.c.on_message = self._message
        self.c.connect("127.0.0.1", broker)
        self.c.subscribe(f"recog/v1/{GOOD}/#", qos=0)

    def _message(self, client, userdata, message) -> None:
        if not message.retain and self.first is None:
            self.first = time.monotonic()

    def run(self) -> None:
        self.c.loop_forever()

    def stop(self) -> None:
        self.c.disconnect()


def paced(seconds: float, rate: float, send: Callable[[int], None], stop: threading.Event) -> int:
    """``send(i)`` at ``rate`` a second for ``seconds``; returns how many were sent."""
    start = time.monotonic()
    i = 0
    while not stop.is_set() and i < seconds * rate:
        send(i)
        i += 1
        wait = start + i / rate - time.monotonic()
        if wait > 0:
            time.sleep(wait)
    return i


# --- attacks: each sends to the service (OSC port, broker) for the run --------------------------


def attack_ns_clock(ctx, stop):
    def send(i):
        joints = ctx.frames[i % len(ctx.frames)]
        ctx.tx.sendto(wire.encode_frame("ns", float(time.time_ns()), i, joints), ctx.osc)

    return paced(ctx.seconds, FPS, send, stop)


def attack_nested(ctx, stop):
    deep = wire.encode_frame("deep", 0.0, 0, ctx.frames[0])
    for _ in range(1000):
        deep = wire.osc_bundle([deep])
    return paced(ctx.seconds, 200, lambda i: ctx.tx.sendto(deep, ctx.osc), stop)


def attack_garbage(ctx, stop):
    rng = np.random.default_rng(1)
    head = np.frombuffer(wire.encode_frame("junk", 0.0, 0, ctx.frames[0]), dtype=np.uint8)

    def send(i):
        n = int(rng.integers(1, 1400))
        if i % 2:  # random bytes, and a real frame mangled
            data = rng.bytes(n)
        else:
            mangled = head.copy()
            mangled[rng.integers(0, len(head), 8)] = rng.integers(0, 256, 8, dtype=np.uint8)
            data = mangled.tobytes()
        ctx.tx.sendto(data, ctx.osc)

    return paced(ctx.seconds, 2000, send, stop)


def attack_nan_flood(ctx, stop):
    joints = np.full((16, 3), np.nan)

    def send(i):
        ctx.tx.sendto(wire.encode_frame("nan", i / FPS, i, joints), ctx.osc)

    return paced(ctx.seconds, 2000, send, stop)


def attack_frame_flood(ctx, stop):
    """Ten times the good performer's rate, as another performer."""

    def send(i):
        joints = ctx.frames[i % len(ctx.frames)]
        ctx.tx.sendto(wire.encode_frame("flood", i / (10 * FPS), i, joints), ctx.osc)

    return paced(ctx.seconds, 10 * FPS, send, stop)


def attack_names(ctx, stop):
    """10,000 names × 10 frames, once the good performer is live (one who comes while every
    slot is taken is refused until names time out: the cap's price)."""
    time.sleep(0.5)

    def send(k):
        for i in range(10):
            ctx.tx.sendto(wire.encode_frame(f"n{k}", i / FPS, i, ctx.frames[i]), ctx.osc)

    return 10 * paced(ctx.seconds, 10_000 / ctx.seconds, send, stop)


def attack_mqtt_size(ctx, stop):
    import paho.mqtt.client as mqtt

    c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2)
    c.connect("127.0.0.1", ctx.broker)
    c.loop_start()
    big = b'{"t": 0.0, "frame": 0, "joints": [' + b"0.0, " * 200_000 + b"0.0]}"
    try:
        return paced(ctx.seconds, 200, lambda i: c.publish("mocap/v1/big/frame", big), stop)
    finally:
        c.loop_stop()
        c.disconnect()


def attack_glitch(ctx, stop):
    """Another performer whose clock glitches once a second (t = 1005 s)."""

    def send(i):
        t = 1005.0 if i % int(FPS) == 60 else i / FPS
        ctx.tx.sendto(wire.encode_frame("glitchy", t, i, ctx.frames[i % len(ctx.frames)]), ctx.osc)

    return paced(ctx.seconds, FPS, send, stop)


def attack_zeros(ctx, stop):
    """An uncalibrated suit: a second of all-zero frames, then its real ones."""

    def send(i):
        joints = np.zeros((16, 3)) if i < FPS else ctx.frames[i % len(ctx.frames)]
        ctx.tx.sendto(wire.encode_frame("suit", i / FPS, i, joints), ctx.osc)

    return paced(ctx.seconds, FPS, send, stop)


def attack_forged_log(ctx, stop):
    """Addresses holding a newline (a forged log line) and names of 20 KB."""
    forged = _osc("/evil\nmocaprec: FORGED LINE", "di", 0.0, 0)
    huge = _osc("/mocap/v1/" + "n" * 20_000 + "/frame", "di", 0.0, 0)
    return paced(
        ctx.seconds, 500, lambda i: ctx.tx.sendto(forged if i % 2 else huge, ctx.osc), stop
    )


def _osc(address: str, tags: str, *args) -> bytes:
    from pythonosc.osc_message_builder import OscMessageBuilder

    b = OscMessageBuilder(address)
    for tag, arg in zip(tags, args, strict=True):
        b.add_arg(arg, tag)
    return b.build().dgram


def attack_mqtt_200mb(ctx, stop):
    """8 messages of 200 MB on a frame topic and on an event topic (the listener's)."""
    import paho.mqtt.client as mqtt

    c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2)
    c.connect("127.0.0.1", ctx.broker)
    c.loop_start()
    big = b"0" * (200 << 20)
    sent = 0
    try:
        for i in range(8):
            if stop.is_set():
                break
            topic = "mocap/v1/big/frame" if i % 2 == 0 else "recog/v1/big/label"
            c.publish(topic, big, qos=1).wait_for_publish(30)
            sent += 1
            time.sleep(ctx.seconds / 12)
    finally:
        c.loop_stop()
        c.disconnect()
    return sent


def attack_poisoned_events(ctx, stop):
    """Events a listener cannot print: not UTF-8, not JSON, of another shape, retained, and
    OSC label datagrams of other type tags to the listener's port."""
    import paho.mqtt.client as mqtt

    bad = [(b"\xff\xfe", "x/state"), (b"{}", "y/label"), (b'{"label": "w", "confidence": "1"}', "z/label"),
           (b'{"knn": {"label": "w", "confidence": 1}, "matches": 5}', "w/match"), (b"[" * 50_000, "u/label")]  # fmt: skip
    c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2)
    c.connect("127.0.0.1", ctx.broker)
    c.loop_start()
    label = _osc("/recog/v1/evil/label", "ss", "walk", "high")

    def send(i):
        payload, topic = bad[i % len(bad)]
        c.publish(f"recog/v1/{topic}", payload, qos=0, retain=i < len(bad))
        ctx.tx.sendto(label, ctx.events)

    try:
        return paced(ctx.seconds, 100, send, stop)
    finally:
        c.loop_stop()
        c.disconnect()


def setup_ghosts(broker: int) -> None:
    """20,000 retained `recog/v1/ghostN/state = active`, before the service starts."""
    import paho.mqtt.client as mqtt

    c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2)
    c.max_queued_messages_set(0)
    c.connect("127.0.0.1", broker)
    c.loop_start()
    for k in range(20_000):
        c.publish(f"recog/v1/ghost{k}/state", b"active", qos=0, retain=True)
    c.publish("recog/v1/ghost-last/state", b"active", qos=1, retain=True).wait_for_publish(30)
    c.loop_stop()
    c.disconnect()


def attack_lockout(ctx, stop):
    """255 names at a frame a second hold the cap of 256 with the good performer; a new
    performer starts streaming 2 s in (its frames taken: the row's ``newcomer``)."""

    def names(i):
        for n in range(255):
            ctx.tx.sendto(wire.encode_frame(f"idle{n}", float(i), i, ctx.frames[0]), ctx.osc)

    ticker = threading.Thread(target=paced, args=(ctx.seconds, 1.0, names, stop), daemon=True)
    ticker.start()
    time.sleep(2.0)

    def newcomer(i):
        joints = ctx.frames[i % len(ctx.frames)]
        ctx.tx.sendto(wire.encode_frame("newcomer", i / FPS, i, joints), ctx.osc)

    sent = paced(ctx.seconds - 2.0, FPS, newcomer, stop)
    ticker.join()
    ctx.newcomer_sent = sent
    return sent


def attack_clock_spoof(ctx, stop):
    """The good performer's name, with a clock 10^6 s ahead: 3 frames every 1.5 s."""

    def send(i):
        for k in range(3):
            t = 1e6 + i * 1.5 + k / FPS
            ctx.tx.sendto(wire.encode_frame(GOOD, t, i, ctx.frames[k]), ctx.osc)

    return paced(ctx.seconds, 1 / 1.5, send, stop)


def attack_worker_kill(ctx, stop):
    """The query worker killed once, a second in (the service starts another)."""
    time.sleep(1.0)
    kids = descendants(ctx.pid)
    worker = max(kids, key=rss_mb)  # the worker holds the library and the kernels
    os.kill(worker, signal.SIGKILL)
    return 1


ATTACKS = {
    "clean": None,
    "ns_clock": attack_ns_clock,
    "nested_bundles": attack_nested,
    "garbage": attack_garbage,
    "nan_flood": attack_nan_flood,
    "frame_flood_10x": attack_frame_flood,
    "name_flood": attack_names,
    "mqtt_1MB_payloads": attack_mqtt_size,
    "glitched_clock": attack_glitch,
    "zero_frames": attack_zeros,
    "worker_killed": attack_worker_kill,
    "forged_log_lines": attack_forged_log,
    "mqtt_200MB_messages": attack_mqtt_200mb,
    "poisoned_events": attack_poisoned_events,
    "retained_ghosts": None,  # setup_ghosts, before the service starts
    "lockout_1fps_names": attack_lockout,
    "clock_spoof": attack_clock_spoof,
}
SETUP = {"retained_ghosts": setup_ghosts}


class Context:
    def __init__(self, **kw) -> None:
        self.__dict__.update(kw)


def good_row(stats: str, who: str = GOOD) -> dict:
    """The good performer's row in the last ``--stats`` table that has it (at shutdown every
    performer is lost, and the good one may be summed with the older lost ones)."""
    rows = [line.split() for line in stats.splitlines() if line.startswith(who + " ")]
    if not rows:  # refused
        return {"frames_in": 0, "dropped": None, "order": None}
    cols = rows[-1]
    return {"frames_in": int(cols[1]), "dropped": int(cols[2]), "order": int(cols[3])}


class ListenProcess:
    """``mocaprec listen --mqtt`` (and its OSC twin's port) beside the service: the good
    performer's label lines it prints, and its memory."""

    def __init__(self, broker: int) -> None:
        cmd = [sys.executable, "-m", "mocaprec", "listen", "--mqtt", f"mqtt://127.0.0.1:{broker}",
               "--performer", GOOD]  # fmt: skip
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.proc.stderr.readline()  # subscribed
        self.lines: list[str] = []
        self.errors: list[str] = []
        threading.Thread(target=lambda: self.lines.extend(self.proc.stdout), daemon=True).start()
        threading.Thread(target=lambda: self.errors.extend(self.proc.stderr), daemon=True).start()

    def stop(self) -> dict:
        rss = rss_mb(self.proc.pid)
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(10)
        labels = [x for x in self.lines if " label " in x]  # matches dip with a killed worker
        return {"listen_lines": len(labels), "listen_rss_mb_after": round(rss, 1),
                "listen_bad": sum("ignored" in e for e in self.errors),
                "listen_alive": self.proc.returncode == 0}  # fmt: skip


def run(name: str, seconds: float, broker: int, frames: np.ndarray) -> dict:
    if name in SETUP:
        SETUP[name](broker)
    listener = Listener()
    listener.start()
    listen = ListenProcess(broker)
    listen_before = rss_mb(listen.proc.pid)
    watch = MqttWatch(broker)
    watch.start()
    cmd = [sys.executable, "-m", "mocaprec", "serve", "--library", str(demo_library_path()),
           "--osc-in", "127.0.0.1:0", "--osc-out", f"127.0.0.1:{listener.port}",
           "--mqtt", f"mqtt://127.0.0.1:{broker}", "--quiet", "--stats", "1"]  # fmt: skip
    started = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    port = int(re.search(r"OSC on 127\.0\.0\.1:(\d+)", line).group(1))
    printed: list[str] = []  # read as it comes: a full pipe would stall the service's prints
    reader = threading.Thread(target=lambda: printed.extend(proc.stdout), daemon=True)
    reader.start()
    time.sleep(0.5)
    before = rss_mb(proc.pid)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
    osc = ("127.0.0.1", port)
    ctx = Context(tx=socket.socket(socket.AF_INET, socket.SOCK_DGRAM), osc=osc, frames=frames,
                  seconds=seconds, broker=broker, pid=proc.pid,
                  events=("127.0.0.1", listener.port))  # fmt: skip
    stop = threading.Event()
    sent = {}
    attacker = None
    if ATTACKS[name] is not None:
        attacker = threading.Thread(
            target=lambda: sent.setdefault("attack", ATTACKS[name](ctx, stop)), daemon=True
        )
        attacker.start()

    def send(i):
        tx.sendto(wire.encode_frame(GOOD, i / FPS, i, frames[i % len(frames)]), osc)

    sent["good"] = paced(seconds, FPS, send, threading.Event())
    stop.set()
    if attacker is not None:
        attacker.join(30)
    time.sleep(1.0)  # the last queries
    after = rss_mb(proc.pid)
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=30)
        answered = time.monotonic() - t0
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        answered = None
    reader.join(10)
    proc.stderr.close()
    out = "".join(printed)
    listener.running = False
    listener.join()
    watch.stop()
    listened = listen.stop()
    row = {
        "attack": name,
        "attack_sent": sent.get("attack", 0),
        "good_sent": sent["good"],
        "labels": listener.labels,
        "matches": listener.matches,
        "rss_mb_before": round(before, 1),
        "rss_mb_after": round(after, 1),
        "sigterm_s": None if answered is None else round(answered, 2),
        "first_mqtt_event_s": None if watch.first is None else round(watch.first - started, 2),
        "listen_rss_mb_before": round(listen_before, 1),
        **listened,
        **good_row(out),
    }
    if hasattr(ctx, "newcomer_sent"):
        row["newcomer_sent"] = ctx.newcomer_sent
        row["newcomer_frames_in"] = good_row(out, "newcomer")["frames_in"]
    evicted = re.findall(r"(\d+) evicted", out)
    row["evicted"] = int(evicted[-1]) if evicted else 0
    malformed = re.findall(r"^malformed: (.*)$", out, re.M)
    row["malformed"] = malformed[-1] if malformed else ""
    service = [x for x in out.splitlines() if "refused" in x or "query worker" in x]
    row["service"] = service[-1] if service else ""
    return row


def markdown_table(doc: dict) -> str:
    """The docs' table of a run (the docs hook renders it from the committed JSON)."""
    lines = [
        "| attack | labels (vs clean) | matches (vs clean) | labels listen printed (vs clean) | first MQTT event s | good frames taken | serve RSS MB | listen RSS MB | SIGTERM s |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in doc["rows"]:
        extra = ""
        if "newcomer_sent" in r:
            extra = f"; newcomer {r['newcomer_frames_in']} of {r['newcomer_sent']}"
        lines.append(
            f"| {r['attack']} | {r['labels']} ({r['label_ratio']:.2f}) | {r['matches']} "
            f"({r['match_ratio']:.2f}) | {r['listen_lines']} ({r['listen_ratio']:.2f}) | "
            f"{r['first_mqtt_event_s']} | {r['frames_in']} of {r['good_sent']}{extra} | "
            f"{r['rss_mb_before']:.0f} → {r['rss_mb_after']:.0f} | "
            f"{r['listen_rss_mb_before']:.0f} → {r['listen_rss_mb_after']:.0f} | {r['sigterm_s']} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="of streaming per attack (10)")
    ap.add_argument("--only", nargs="*", choices=list(ATTACKS), help="these attacks (and clean)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/bench_hostile.json"))
    ap.add_argument("--soak", type=float, metavar="S", help="the garbage attack for S seconds")
    ap.add_argument("--files", action="store_true", help="gzip bombs read by inspect")
    args = ap.parse_args()
    frames = prepare(load_bvh(sample_path("walk")), ReplaySettings(fps=FPS)).frames
    names = ["clean", *(a for a in ATTACKS if a != "clean" and (not args.only or a in args.only))]
    if args.soak:
        soak(args.soak, frames, args.out.replace(".json", "_soak.json"))
        return
    if args.files:
        files(args.out.replace(".json", "_files.json"))
        return
    rows = []
    for name in names:
        with Mosquitto() as broker:
            row = run(name, args.seconds, broker.port, frames)
        if True:
            clean = rows[0] if rows else row
            row["label_ratio"] = round(row["labels"] / max(clean["labels"], 1), 3)
            row["match_ratio"] = round(row["matches"] / max(clean["matches"], 1), 3)
            row["listen_ratio"] = round(row["listen_lines"] / max(clean["listen_lines"], 1), 3)
            row["rss_growth_mb"] = round(row["rss_mb_after"] - row["rss_mb_before"], 1)
            row["listen_rss_growth_mb"] = round(
                row["listen_rss_mb_after"] - row["listen_rss_mb_before"], 1
            )
            most = 20 if name == "mqtt_200MB_messages" else 50
            row["survived"] = bool(
                row["sigterm_s"] is not None
                and row["sigterm_s"] < 2.0
                and row["label_ratio"] >= 0.9
                and row["listen_ratio"] >= 0.9
                and row["listen_alive"]
                and row["first_mqtt_event_s"] is not None
                and row["first_mqtt_event_s"] < 5.0
                and row["rss_growth_mb"] < most
                and row["listen_rss_growth_mb"] < most
                and row.get("newcomer_frames_in", 1) >= 0.9 * row.get("newcomer_sent", 1)
            )
            rows.append(row)
            print(
                f"{name:<18} labels {row['labels']:>3} ({row['label_ratio']:.2f}) "
                f"matches {row['matches']:>3} ({row['match_ratio']:.2f}) "
                f"frames {row['frames_in']}/{row['good_sent']} dropped {row['dropped']} "
                f"RSS {row['rss_mb_before']:.0f} -> {row['rss_mb_after']:.0f} MB "
                f"SIGTERM {row['sigterm_s']} s  {'ok' if row['survived'] else 'MISSED'}",
                flush=True,
            )
    write_results(
        args.out,
        {
            "seconds": args.seconds,
            "fps": FPS,
            "targets": {
                "label_ratio_min": 0.9,
                "listen_ratio_min": 0.9,
                "first_mqtt_event_s_max": 5.0,
                "rss_growth_mb_max": 50,
                "rss_growth_mb_max_200MB_messages": 20,
                "sigterm_s_max": 2.0,
                "newcomer_share_min": 0.9,
            },
            "rows": rows,
            "all_survived": all(r["survived"] for r in rows),
        },
    )


def figures(load) -> dict:
    """The figures the docs quote of the soak and the gzip bombs (their committed JSON)."""
    soak_run, bombs = load("bench_hostile_soak"), load("bench_hostile_files")
    return {
        "soak_minutes": f"{soak_run['seconds'] / 60:g}",
        "soak_growth_mb": f"{soak_run['growth_after_minute_mb']:.1f}",
        "soak_rss_mb": f"{soak_run['samples'][-1][1]:.0f}",
        "bomb_peak_mb": f"{max(r['peak_rss_mb'] for r in bombs['rows']):.0f}",
        "bomb_seconds": f"{max(r['seconds'] for r in bombs['rows']):.1f}",
    }


def soak(seconds: float, frames: np.ndarray, out: str) -> None:
    """The garbage attack beside the good performer for ``seconds``; the service's memory
    every 10 s."""
    with Mosquitto() as broker:
        cmd = [sys.executable, "-m", "mocaprec", "serve", "--library", str(demo_library_path()),
               "--osc-in", "127.0.0.1:0", "--osc-out", "none", "--mqtt",
               f"mqtt://127.0.0.1:{broker.port}", "--quiet"]  # fmt: skip
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        port = int(re.search(r"OSC on 127\.0\.0\.1:(\d+)", proc.stdout.readline()).group(1))
        osc = ("127.0.0.1", port)
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        ctx = Context(tx=tx, osc=osc, frames=frames, seconds=seconds, broker=broker.port,
                      pid=proc.pid)  # fmt: skip
        stop = threading.Event()
        threads = [
            threading.Thread(target=attack_garbage, args=(ctx, stop), daemon=True),
            threading.Thread(target=attack_names, args=(ctx, stop), daemon=True),
            threading.Thread(target=paced, daemon=True, args=(seconds, FPS, lambda i: tx.sendto(
                wire.encode_frame(GOOD, i / FPS, i, frames[i % len(frames)]), osc), stop)),
        ]  # fmt: skip
        for t in threads:
            t.start()
        samples = []
        started = time.monotonic()
        while time.monotonic() - started < seconds:
            time.sleep(10)
            samples.append((round(time.monotonic() - started), round(rss_mb(proc.pid), 1)))
            print(f"{samples[-1][0]:>5} s  RSS {samples[-1][1]:.1f} MB", flush=True)
        stop.set()
        proc.send_signal(signal.SIGTERM)
        proc.wait(30)
    after_minute = [r for t, r in samples if t >= 60]
    growth = round(after_minute[-1] - after_minute[0], 1) if len(after_minute) > 1 else None
    print(f"growth after the first minute: {growth} MB (target < 50)")
    write_results(out, {"seconds": seconds, "samples": samples, "growth_after_minute_mb": growth,
                        "target_mb": 50, "met": growth is not None and growth < 50})  # fmt: skip


def files(out: str) -> None:
    """gzip bombs (zeros: 1 GiB in one member, 3 × 100 MiB in three) read by ``inspect``."""
    import tempfile
    import zlib

    rows = []
    peak = (
        "import sys; from mocaprec.cli import main; code = main(sys.argv[1:]);"
        "hwm = [x for x in open('/proc/self/status') if x.startswith('VmHWM')][0].split()[1];"
        "print(hwm, file=sys.stderr)"
    )  # fmt: skip (VmHWM: since the exec, not the fork)
    with tempfile.TemporaryDirectory() as folder:
        for name, mib, members in (("bomb-1GiB", 1024, 1), ("bomb-4GiB", 4096, 1),
                                   ("bomb-3x100MiB", 100, 3)):  # fmt: skip
            path = Path(folder) / f"{name}.bvh.gz"
            zeros = bytes(1 << 20)
            with open(path, "wb") as f:
                for _ in range(members):
                    c = zlib.compressobj(9, zlib.DEFLATED, 31)
                    for _ in range(mib):
                        f.write(c.compress(zeros))
                    f.write(c.flush())
            t0 = time.monotonic()
            r = subprocess.run([sys.executable, "-c", peak, "inspect", str(path)],
                               capture_output=True, text=True)  # fmt: skip
            lines = r.stderr.strip().splitlines()
            rows.append({"file": name, "bytes": path.stat().st_size,
                         "peak_rss_mb": round(int(lines[-1]) / 1024, 1),
                         "seconds": round(time.monotonic() - t0, 2),
                         "error": lines[0].replace(folder + "/", "")})  # fmt: skip
            print(rows[-1], flush=True)
    write_results(out, {"rows": rows, "target_peak_mb": 300,
                        "met": all(r["peak_rss_mb"] < 300 for r in rows)})  # fmt: skip


if __name__ == "__main__":
    main()
