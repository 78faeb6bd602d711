"""The board's page in Debian's chromium: how soon a label change is on the page, and what
the tab holds over a long session, in one run.

Run from the project root (needs Debian's chromium and the test extra's playwright)::

    python benchmarks/bench_board.py                  # table, results/bench_board.json
    python benchmarks/bench_board.py --minutes 1      # a shorter soak

A board in this process is fed documents as a service feeds it (``BoardState.take``), for
``--performers`` performers (8): each a pose 30 times a second, a rule label 4 times a
second and a match every half second, all changing. Latency: the time from the ``take``
of a label change to the moment the page's card shows it (a MutationObserver in the page
notes when, on the same clock: both are this machine's ``Date.now()``/``time.time()``),
over every change of the first performer. Memory: the tab's JavaScript heap and its DOM
nodes (Chrome's ``Performance.getMetrics``), sampled every 10 s over ``--minutes``
minutes (10), and the growth per hour fitted to the second half of them (the first
minutes fill caches and the timeline's minute).
"""

from __future__ import annotations

import argparse
import asyncio
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import markdown, write_results  # noqa: E402

from mocaprec.board.server import Board  # noqa: E402
from mocaprec.board.state import BoardState  # noqa: E402
from mocaprec.cli.progress import progress  # noqa: E402
from mocaprec.engine.clip import load_clip  # noqa: E402
from mocaprec.engine.pose import pose_view  # noqa: E402
from mocaprec.engine.samples import sample_path  # noqa: E402

ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]  # fmt: skip
WATCH = """() => {
  window.__seen = [];
  new MutationObserver((records) => {
    for (const r of records) {
      const el = r.target.nodeType === 1 ? r.target : r.target.parentElement;
      if (el && el.classList.contains('rule-label')) window.__seen.push([Date.now() / 1000, el.textContent]);
    }
  }).observe(document.body, {subtree: true, childList: true, characterData: true});
}"""


async def feeding(state: BoardState, performers: int, stop: asyncio.Event, said: dict) -> None:
    """The documents a service of ``performers`` sends a board, on the wall clock."""
    clip = load_clip(sample_path("walk"))
    poses = pose_view(clip.model_positions, clip.body.up, clip.body.scale).round(3).tolist()
    k = 0
    started = time.perf_counter()
    while not stop.is_set():
        t = k / 30
        for p in range(performers):
            name = f"p{p}"
            state.take({"performer": name, "kind": "pose", "t": t, "frame": k,
                        "joints": poses[k % len(poses)]})  # fmt: skip
            if k % 8 == 0:
                label = f"label-{k // 8}"
                if p == 0:
                    said[label] = time.time()
                state.take({"performer": name, "kind": "label", "label": label, "confidence": 0.9})
            if k % 15 == 0:
                state.take({"performer": name, "kind": "match",
                            "knn": {"label": f"lib-{k // 15 % 7}", "confidence": 0.8},
                            "matches": [{"clip": f"clip{j}@{k}", "label": "walk", "distance": j / 10}
                                        for j in range(5)]})  # fmt: skip
        k += 1
        await asyncio.sleep(max(0.0, started + k / 30 - time.perf_counter()))


async def run(args) -> dict:
    from playwright.async_api import async_playwright

    exe = shutil.which("chromium") or "/usr/bin/chromium"
    state = BoardState()
    said: dict[str, float] = {}
    stop = asyncio.Event()
    samples = []
    async with Board(state, port=0) as board, async_playwright() as pw:
        browser = await pw.chromium.launch(executable_path=exe, args=ARGS)
        page = await browser.new_page()
        await page.goto(board.url)
        await page.evaluate(WATCH)
        cdp = await page.context.new_cdp_session(page)
        await cdp.send("Performance.enable")
        feeder = asyncio.create_task(feeding(state, args.performers, stop, said))
        started = time.perf_counter()
        for _ in progress(range(int(args.minutes * 6)), label="soak"):
            await asyncio.sleep(10)
            metrics = {
                m["name"]: m["value"] for m in (await cdp.send("Performance.getMetrics"))["metrics"]
            }
            samples.append({"seconds": round(time.perf_counter() - started, 1),
                            "js_heap_mb": round(metrics["JSHeapUsedSize"] / 2**20, 2),
                            "nodes": int(metrics["Nodes"])})  # fmt: skip
        seen = await page.evaluate("() => window.__seen")
        stop.set()
        await feeder
        await browser.close()
    shown: dict[str, float] = {}
    for when, text in seen:
        shown.setdefault(text, when)
    latency = np.array([shown[k] - said[k] for k in said if k in shown]) * 1e3
    half = samples[len(samples) // 2 :]
    hours = np.array([s["seconds"] for s in half]) / 3600
    slope = (
        float(np.polyfit(hours, [s["js_heap_mb"] for s in half], 1)[0]) if len(half) > 1 else 0.0
    )
    return {
        "performers": args.performers,
        "minutes": args.minutes,
        "label_changes": len(said),
        "label_changes_shown": int(latency.size),
        "latency_ms": {
            q: round(float(np.percentile(latency, int(q[1:]))), 1) for q in ("p50", "p95", "p99")
        },
        "samples": samples,
        "js_heap_mb_last": samples[-1]["js_heap_mb"],
        "js_heap_mb_per_hour": round(slope, 2),
        "js_heap_mb_in_an_hour": round(
            samples[-1]["js_heap_mb"] + slope * (1 - samples[-1]["seconds"] / 3600), 1
        ),
    }


def markdown_table(doc: dict) -> str:
    lat = doc["latency_ms"]
    return markdown(
        ["performers", "label change to page p50 / p95 / p99 ms", "changes shown",
         f"JS heap after {doc['minutes']:g} min", "growth", "JS heap in an hour (fitted)"],
        [[doc["performers"], f"{lat['p50']} / {lat['p95']} / {lat['p99']}",
          f"{doc['label_changes_shown']} of {doc['label_changes']}",
          f"{doc['js_heap_mb_last']} MB", f"{doc['js_heap_mb_per_hour']} MB/h",
          f"{doc['js_heap_mb_in_an_hour']} MB"]],
    )  # fmt: skip


def figures(load) -> dict[str, str]:
    doc = load("bench_board")
    return {
        "p95": f"{doc['latency_ms']['p95']:.0f} ms",
        "heap_hour": f"{doc['js_heap_mb_in_an_hour']:.0f} MB",
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--performers", type=int, default=8, help="performers fed (default 8)")
    ap.add_argument("--minutes", type=float, default=10.0, help="minutes of the soak (default 10)")
    args = ap.parse_args()
    doc = asyncio.run(run(args))
    print(markdown_table(doc))
    write_results(ROOT / "benchmarks" / "results" / "bench_board.json", doc)


if __name__ == "__main__":
    main()
