"""Helpers of the live benchmarks: a mosquitto on a free port, a paced sender process."""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Mosquitto:
    """A mosquitto broker on a free loopback port (TCP_NODELAY on), as a context manager."""

    def __enter__(self) -> Mosquitto:
        exe = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
        self.port = free_port()
        self.folder = tempfile.TemporaryDirectory()
        conf = Path(self.folder.name) / "mosquitto.conf"
        conf.write_text(
            f"listener {self.port} 127.0.0.1\nallow_anonymous true\nset_tcp_nodelay true\n"
            "persistence false\nmax_queued_messages 100000\n"
        )
        self.proc = subprocess.Popen([exe, "-c", str(conf)], stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.2):
                    return self
            except OSError:
                time.sleep(0.05)
        raise RuntimeError("mosquitto did not start")

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    def __exit__(self, *exc) -> None:
        self.proc.terminate()
        self.proc.wait(5)
        self.folder.cleanup()


SENDER = r"""
import json, socket, sys, time
sys.path.insert(0, {root!r})
import numpy as np
from mocaprec.engine.bvh import load_bvh
from mocaprec.engine.samples import sample_path
from mocaprec.replay.player import ReplaySettings, prepare
from mocaprec.stream import wire

transport, target, performers, fps, seconds, form = {args!r}
frames = prepare(load_bvh(sample_path("walk")), ReplaySettings(fps=fps)).frames
if form == "keypoints":  # as a camera app sends MediaPipe's landmarks
    from mocaprec.replay.player import KEYPOINT_LAYOUT, landmarks
    frames = landmarks(frames)
names = ["p%02d" % k for k in range(performers)]
n = int(seconds * fps)
sent = 0
late = 0
if transport == "osc":
    host, port = target
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
    def send(k, i):
        if form == "keypoints":
            data = wire.encode_keypoints(names[k], i / fps, i, frames[i % len(frames)], KEYPOINT_LAYOUT)
        else:
            data = wire.encode_frame(names[k], i / fps, i, frames[i % len(frames)])
        tx.sendto(data, (host, port))
else:
    import paho.mqtt.client as mqtt
    host, port = target
    c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2)
    c.max_queued_messages_set(0)
    c.connect(host, port)
    c.socket().setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    c.loop_start()
    kind = "keypoints/" + KEYPOINT_LAYOUT if form == "keypoints" else "frame"
    code = wire.KIND_KEYPOINTS if form == "keypoints" else wire.KIND_POSITIONS
    topics = ["mocap/v1/%s/%s" % (p, kind) for p in names]
    def send(k, i):
        c.publish(topics[k], wire.encode_binary(i / fps, i, frames[i % len(frames)], code), qos=0)
start = time.monotonic() + 0.2
for i in range(n):
    due = start + i / fps
    wait = due - time.monotonic()
    if wait > 0:
        time.sleep(wait)
    elif wait < -0.5 / fps:
        late += 1
    for k in range(performers):
        send(k, i)
        sent += 1
if transport != "osc":
    time.sleep(0.5)
    c.loop_stop()
    c.disconnect()
print(json.dumps({{"sent": sent, "late_ticks": late, "seconds": time.monotonic() - start}}))
"""


def start_sender(
    transport: str,
    target: tuple[str, int],
    performers: int,
    fps: float,
    seconds: float,
    form: str = "frame",
):
    """A separate process that sends ``performers`` walks at ``fps`` for ``seconds``, as frames
    of the 16 joints or (``form="keypoints"``) as a camera app's landmarks; prints a JSON line."""
    code = SENDER.format(root=str(ROOT), args=(transport, target, performers, fps, seconds, form))
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
