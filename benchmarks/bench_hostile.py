"""Hostile and careless senders beside one good performer, against a real ``mocaprec serve``.

Run from the project root (needs mosquitto)::

    python benchmarks/bench_hostile.py      # table, and benchmarks/results/bench_hostile.json

Each row starts ``mocaprec serve`` (the demo library, its query worker in a
process, OSC in and out, MQTT through a local mosquitto), lets one good
performer stream a walk at 120 fps over OSC for ``--seconds`` while the
attack runs, then sends SIGTERM. It reports the good performer's label and
match events against the clean row (the target: within 10 %), its frames
taken and dropped (from ``--stats``), the service's resident memory before
the attack and at its end (target: growth under 50 MB), and how long
SIGTERM took (target: under 2 s).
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

from engine.bvh import load_bvh  # noqa: E402
from engine.samples import sample_path  # noqa: E402
from replay.demo import demo_library_path  # noqa: E402
from replay.player import ReplaySettings, prepare  # noqa: E402
from stream import wire  # noqa: E402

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
}


class Context:
    def __init__(self, **kw) -> None:
        self.__dict__.update(kw)


def good_row(stats: str) -> dict:
    """The good performer's row in the last ``--stats`` table that has it (at shutdown every
    performer is lost, and the good one may be summed with the older lost ones)."""
    rows = [line.split() for line in stats.splitlines() if line.startswith(GOOD + " ")]
    if not rows:  # refused
        return {"frames_in": 0, "dropped": None, "order": None}
    cols = rows[-1]
    return {"frames_in": int(cols[1]), "dropped": int(cols[2]), "order": int(cols[3])}


def run(name: str, seconds: float, broker: int, frames: np.ndarray) -> dict:
    listener = Listener()
    listener.start()
    cmd = [sys.executable, "-m", "mocaprec", "serve", "--library", str(demo_library_path()),
           "--osc-in", "127.0.0.1:0", "--osc-out", f"127.0.0.1:{listener.port}",
           "--mqtt", f"mqtt://127.0.0.1:{broker}", "--quiet", "--stats", "1"]  # fmt: skip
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
                  seconds=seconds, broker=broker, pid=proc.pid)  # fmt: skip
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
    row = {
        "attack": name,
        "attack_sent": sent.get("attack", 0),
        "good_sent": sent["good"],
        "labels": listener.labels,
        "matches": listener.matches,
        "rss_mb_before": round(before, 1),
        "rss_mb_after": round(after, 1),
        "sigterm_s": None if answered is None else round(answered, 2),
        **good_row(out),
    }
    malformed = re.findall(r"^malformed: (.*)$", out, re.M)
    row["malformed"] = malformed[-1] if malformed else ""
    service = [x for x in out.splitlines() if "refused" in x or "query worker" in x]
    row["service"] = service[-1] if service else ""
    return row


def markdown_table(doc: dict) -> str:
    """The docs' table of a run (the docs hook renders it from the committed JSON)."""
    lines = [
        "| attack | labels (vs clean) | matches (vs clean) | good frames taken | RSS MB before → after | SIGTERM s |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in doc["rows"]:
        lines.append(
            f"| {r['attack']} | {r['labels']} ({r['label_ratio']:.2f}) | {r['matches']} "
            f"({r['match_ratio']:.2f}) | {r['frames_in']} of {r['good_sent']} | "
            f"{r['rss_mb_before']:.0f} → {r['rss_mb_after']:.0f} | {r['sigterm_s']} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="of streaming per attack (10)")
    ap.add_argument("--only", nargs="*", choices=list(ATTACKS), help="these attacks (and clean)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/bench_hostile.json"))
    args = ap.parse_args()
    frames = prepare(load_bvh(sample_path("walk")), ReplaySettings(fps=FPS)).frames
    names = ["clean", *(a for a in ATTACKS if a != "clean" and (not args.only or a in args.only))]
    rows = []
    with Mosquitto() as broker:
        for name in names:
            row = run(name, args.seconds, broker.port, frames)
            clean = rows[0] if rows else row
            row["label_ratio"] = round(row["labels"] / max(clean["labels"], 1), 3)
            row["match_ratio"] = round(row["matches"] / max(clean["matches"], 1), 3)
            row["rss_growth_mb"] = round(row["rss_mb_after"] - row["rss_mb_before"], 1)
            row["survived"] = bool(
                row["sigterm_s"] is not None
                and row["sigterm_s"] < 2.0
                and row["label_ratio"] >= 0.9
                and row["rss_growth_mb"] < 50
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
            "targets": {"label_ratio_min": 0.9, "rss_growth_mb_max": 50, "sigterm_s_max": 2.0},
            "rows": rows,
            "all_survived": all(r["survived"] for r in rows),
        },
    )


if __name__ == "__main__":
    main()
