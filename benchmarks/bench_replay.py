"""How many frames per second ``replay --speed 0`` pushes, over OSC and MQTT.

Run from the project root (needs mosquitto for the MQTT rows)::

    python benchmarks/bench_replay.py       # table, and benchmarks/results/bench_replay.json

Eight performers play a real walk resampled to 120 fps without pacing,
through the replayer's own sinks (the code ``mocaprec replay`` runs): OSC to
a bound loopback socket nobody reads (the kernel drops what overflows, which
costs the sender nothing), MQTT at QoS 0 to a local mosquitto with the JSON
and the binary payloads. Beside it, in the same run, a bare python-osc
``SimpleUDPClient`` sending the same 48-float message: the ratio says what
the replayer's pacing loop and encoder cost; each row is the median of
``TRIALS`` runs, all of them in the JSON. Each sink also sends the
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
from _results import markdown  # noqa: E402

from mocaprec.engine.samples import sample_path  # noqa: E402
from mocaprec.replay.player import ReplaySettings, Track, load_clips, replay  # noqa: E402
from mocaprec.stream.client import MqttSender, OscSender  # noqa: E402

PERFORMERS = 8
STREAM_MAX = 32 * 120


def tracks(form: str = "positions") -> list[Track]:
    settings = ReplaySettings(speed=0, fps=120, form=form)
    clips = load_clips([sample_path("walk")], settings, print)
    return [Track(f"p{k}", clips, settings) for k in range(PERFORMERS)]


#: runs of each row: the median is reported, all of them beside it (over MQTT the client
#: and the broker share the two cores with the replayer, and one run says little)
TRIALS = 3


def _row(runs: list[tuple[int, float]]) -> dict:
    """The median of ``(frames, seconds)`` runs by rate, with every run's rate."""
    rates = [frames / seconds for frames, seconds in runs]
    frames, seconds = runs[sorted(range(len(runs)), key=rates.__getitem__)[len(runs) // 2]]
    return {
        "frames": frames,
        "seconds": round(seconds, 3),
        "frames_per_second": round(frames / seconds, 1),
        "trials_frames_per_second": [round(r, 1) for r in rates],
    }


async def rate(sink, form: str = "positions") -> dict:
    runs = []
    for _ in range(TRIALS):
        ts = tracks(form)
        t0 = time.perf_counter()
        progresses = await replay(ts, sink, show_progress=False)
        runs.append((sum(p.frames for p in progresses), time.perf_counter() - t0))
    return _row(runs)


def bare_python_osc(n: int, port: int) -> dict:
    from pythonosc.udp_client import SimpleUDPClient

    frames = tracks()[0].clips[0].frames
    c = SimpleUDPClient("127.0.0.1", port)
    runs = []
    for _ in range(TRIALS):
        t0 = time.perf_counter()
        for i in range(n):
            f = frames[i % len(frames)].reshape(-1)
            c.send_message("/mocap/v1/p0/frame", [float(i / 120), i, *map(float, f)])
        runs.append((n, time.perf_counter() - t0))
    return _row(runs)


async def main_async() -> dict:
    rows = {}
    sink_socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink_socket.bind(("127.0.0.1", 0))
    port = sink_socket.getsockname()[1]
    osc = await OscSender("127.0.0.1", port, print).open()
    rows["osc"] = await rate(osc)
    rows["osc keypoints"] = await rate(osc, "keypoints")
    await osc.close()
    rows["python-osc SimpleUDPClient"] = bare_python_osc(rows["osc"]["frames"], port)
    sink_socket.close()
    with Mosquitto() as broker:
        for binary in (False, True):
            sink = await MqttSender(broker.url, print, binary=binary).open()
            name = "mqtt binary" if binary else "mqtt json"
            rows[name] = await rate(sink)
            rows[f"{name} keypoints"] = await rate(sink, "keypoints")
            await sink.close()
    return rows


#: the docs' name of each row
NAMES = {
    "osc": "`replay` over OSC",
    "osc keypoints": "`replay` over OSC, keypoints form",
    "python-osc SimpleUDPClient": "bare python-osc `SimpleUDPClient.send_message`, same message",
    "mqtt json": "`replay` over MQTT, JSON payload (QoS 0)",
    "mqtt json keypoints": "`replay` over MQTT, JSON payload, keypoints form",
    "mqtt binary": "`replay` over MQTT, binary payload (QoS 0)",
    "mqtt binary keypoints": "`replay` over MQTT, binary payload, keypoints form",
}


def markdown_table(doc: dict) -> str:
    """The docs' table of a run (the docs hook renders it from the committed JSON)."""
    offered = doc["stream_benchmark_max_offered"]
    rows = [
        (NAMES[key], f"{row['frames_per_second']:,.0f}",
         f"{row['frames_per_second'] / offered:.1f}",
         f"{min(row['trials_frames_per_second']):,.0f}–{max(row['trials_frames_per_second']):,.0f}")
        for key, row in doc["rows"].items()
    ]  # fmt: skip
    header = ("sender", "frames/s", f"× the stream benchmark's {offered:,.0f}", "runs, low–high")
    return markdown(header, rows)


def main() -> None:
    rows = asyncio.run(main_async())
    print(f"{'sender':<28} {'frames':>8} {'seconds':>8} {'frames/s':>10}  x stream max  trials")
    for name, r in rows.items():
        print(
            f"{name:<28} {r['frames']:>8} {r['seconds']:>8} {r['frames_per_second']:>10.0f}  "
            f"{r['frames_per_second'] / STREAM_MAX:8.1f}      "
            + ", ".join(f"{x:.0f}" for x in r["trials_frames_per_second"])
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
