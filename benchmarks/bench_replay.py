"""How many frames per second ``replay --speed 0`` pushes, over OSC and MQTT.

Run from the project root (needs mosquitto for the MQTT rows)::

    python benchmarks/bench_replay.py       # table, and benchmarks/results/bench_replay.json

Eight performers play a real walk resampled to 120 fps without pacing,
through the replayer's own sinks (the code ``mocaprec replay`` runs): OSC to
a bound loopback socket nobody reads (the kernel drops what overflows, which
costs the sender nothing), MQTT at QoS 0 to a local mosquitto with the JSON
and the binary payloads. Beside it, in the same run, a bare python-osc
``SimpleUDPClient`` sending the same 48-float message: the ratio says what
the replayer's pacing loop and encoder cost. Each sink also sends the
keypoints form (``--form keypoints``: MediaPipe's 33 landmarks a message, made
once a file). The stream benchmark offers at most 32 × 120 = 3,840 frames/s;
the replayer must be well above that.
"""

from __future__ import annotations

import asyncio
import json
import platform
import socket
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _live import Mosquitto  # noqa: E402

from engine.samples import sample_path  # noqa: E402
from replay.player import MqttSink, OscSink, ReplaySettings, Track, load_clips, replay  # noqa: E402

PERFORMERS = 8
STREAM_MAX = 32 * 120


def tracks(form: str = "positions") -> list[Track]:
    settings = ReplaySettings(speed=0, fps=120, form=form)
    clips = load_clips([sample_path("walk")], settings, print)
    return [Track(f"p{k}", clips, settings) for k in range(PERFORMERS)]


async def rate(sink, form: str = "positions") -> dict:
    ts = tracks(form)
    t0 = time.perf_counter()
    progresses = await replay(ts, sink, show_progress=False)
    elapsed = time.perf_counter() - t0
    frames = sum(p.frames for p in progresses)
    return {
        "frames": frames,
        "seconds": round(elapsed, 3),
        "frames_per_second": round(frames / elapsed, 1),
    }


def bare_python_osc(n: int, port: int) -> dict:
    from pythonosc.udp_client import SimpleUDPClient

    frames = tracks()[0].clips[0].frames
    c = SimpleUDPClient("127.0.0.1", port)
    t0 = time.perf_counter()
    for i in range(n):
        f = frames[i % len(frames)].reshape(-1)
        c.send_message("/mocap/v1/p0/frame", [float(i / 120), i, *map(float, f)])
    elapsed = time.perf_counter() - t0
    return {"frames": n, "seconds": round(elapsed, 3), "frames_per_second": round(n / elapsed, 1)}


async def main_async() -> dict:
    rows = {}
    sink_socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink_socket.bind(("127.0.0.1", 0))
    port = sink_socket.getsockname()[1]
    osc = await OscSink("127.0.0.1", port, print).open()
    rows["osc"] = await rate(osc)
    rows["osc keypoints"] = await rate(osc, "keypoints")
    await osc.close()
    rows["python-osc SimpleUDPClient"] = bare_python_osc(rows["osc"]["frames"], port)
    sink_socket.close()
    with Mosquitto() as broker:
        for binary in (False, True):
            sink = await MqttSink(broker.url, print, binary=binary).open()
            name = "mqtt binary" if binary else "mqtt json"
            rows[name] = await rate(sink)
            rows[f"{name} keypoints"] = await rate(sink, "keypoints")
            await sink.close()
    return rows


def main() -> None:
    rows = asyncio.run(main_async())
    print(f"{'sender':<28} {'frames':>8} {'seconds':>8} {'frames/s':>10}  x stream max")
    for name, r in rows.items():
        print(
            f"{name:<28} {r['frames']:>8} {r['seconds']:>8} {r['frames_per_second']:>10.0f}  "
            f"{r['frames_per_second'] / STREAM_MAX:8.1f}"
        )
    ratio = (
        rows["osc"]["frames_per_second"] / rows["python-osc SimpleUDPClient"]["frames_per_second"]
    )
    print(f"replay OSC / bare python-osc client: {ratio:.2f}x")
    doc = {
        "rows": rows,
        "replay_osc_over_python_osc": round(ratio, 3),
        "stream_benchmark_max_offered": STREAM_MAX,
        "command": "python benchmarks/bench_replay.py",
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
    }
    out = ROOT / "benchmarks" / "results" / "bench_replay.json"
    out.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"written to {out}")


if __name__ == "__main__":
    main()
