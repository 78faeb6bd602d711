"""Shared fixtures: the real clips of ../shared/data/bandai-namco and a real MQTT broker."""

from __future__ import annotations

import asyncio
import csv
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
from hypothesis import settings

# no deadline on any example: a test asserts what code computes, never how fast a busy
# machine computed it (hypothesis' 200 ms default failed on a loaded machine)
settings.register_profile("mocaprec", deadline=None)
settings.load_profile("mocaprec")

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("MOCAPREC_DATA", ROOT.parent / "shared" / "data" / "bandai-namco"))


def manifest() -> list[dict[str, str]]:
    """Rows of the dataset manifest (path, dataset, content, style, frames, fps)."""
    with open(DATA / "manifest.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def clips(
    content: str, dataset: str = "dataset-2", style: str | None = None, n: int = 3
) -> list[Path]:
    """The first ``n`` clips of a content (and style), as paths."""
    rows = [
        r
        for r in manifest()
        if r["content"] == content
        and r["dataset"] == dataset
        and (style is None or r["style"] == style)
    ]
    return [DATA / r["path"] for r in rows[:n]]


@pytest.fixture(scope="session")
def data_dir() -> Path:
    if not (DATA / "manifest.csv").is_file():
        pytest.fail(f"the Bandai Namco clips are expected at {DATA} (or set MOCAPREC_DATA)")
    return DATA


# --- tests off the wall clock ------------------------------------------------------

SLEEP_BUDGET = 0.5  # seconds a test not marked slow may sleep, all its sleeps together
TESTS = str(Path(__file__).parent)
_async_sleep, _time_sleep = asyncio.sleep, time.sleep


@pytest.fixture(autouse=True)
def sleep_budget(request, monkeypatch):
    """Count the seconds a test's own code asks to sleep (not the code under test's, not
    ``until``'s polls) and fail a test over ``SLEEP_BUDGET`` that is not marked slow (the few
    end-to-end runs on real time): a fixed sleep is a guess at how fast a machine is."""
    slept = [0.0]

    def by_a_test() -> bool:
        name = sys._getframe(2).f_code.co_filename
        return name.startswith(TESTS) and not name.endswith("conftest.py")

    def async_sleep(delay, result=None):
        if by_a_test():
            slept[0] += delay
        return _async_sleep(delay, result)

    def time_sleep(delay):
        if by_a_test():
            slept[0] += delay
        _time_sleep(delay)

    monkeypatch.setattr(asyncio, "sleep", async_sleep)
    monkeypatch.setattr(time, "sleep", time_sleep)
    yield slept
    if slept[0] > SLEEP_BUDGET and not request.node.get_closest_marker("slow"):
        report = os.environ.get("MOCAPREC_SLEEP_REPORT")
        if report:
            with open(report, "a") as fh:
                fh.write(f"{slept[0]:.2f} {request.node.nodeid}\n")
            return
        pytest.fail(
            f"the test slept {slept[0]:.2f} s (budget {SLEEP_BUDGET} s): wait for what it waits for"
        )


async def until(predicate, timeout: float = 30.0, what: str = "the condition") -> None:
    """Wait until ``predicate()`` holds (polled each 5 ms), failing after ``timeout``
    seconds: a wait for what a test waits for, however busy the machine is."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while not predicate():
        if loop.time() > deadline:
            pytest.fail(f"{what} did not hold within {timeout} s")
        await _async_sleep(0.005)


def until_sync(predicate, timeout: float = 30.0, what: str = "the condition") -> None:
    """``until`` for a test outside the event loop (a process watched from outside)."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"{what} did not hold within {timeout} s")
        _time_sleep(0.005)


# --- a real MQTT broker --------------------------------------------------------------


@dataclass(frozen=True)
class Broker:
    host: str
    port: int
    kind: str  # "mosquitto" or "amqtt"

    @property
    def url(self) -> str:
        return f"mqtt://{self.host}:{self.port}"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for_port(port: int, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise RuntimeError(f"no MQTT broker came up on 127.0.0.1:{port} within {timeout} s")


def find_mosquitto() -> str | None:
    return shutil.which("mosquitto") or next(
        (p for p in ("/usr/sbin/mosquitto", "/usr/local/sbin/mosquitto") if os.access(p, os.X_OK)),
        None,
    )


def _start_amqtt(port: int):
    """An in-process amqtt broker on its own event loop thread; returns a stop function."""
    from amqtt.broker import Broker as AmqttBroker

    loop = asyncio.new_event_loop()
    started = threading.Event()
    holder: dict = {}

    def run() -> None:
        asyncio.set_event_loop(loop)

        async def start() -> None:
            config = {
                "listeners": {"default": {"type": "tcp", "bind": f"127.0.0.1:{port}"}},
                "plugins": {
                    "amqtt.plugins.authentication.AnonymousAuthPlugin": {"allow_anonymous": True}
                },
            }
            broker = AmqttBroker(config)
            await broker.start()
            holder["broker"] = broker
            started.set()

        loop.run_until_complete(start())
        loop.run_forever()
        loop.close()

    thread = threading.Thread(target=run, name="amqtt-broker", daemon=True)
    thread.start()
    if not started.wait(10):
        raise RuntimeError("the in-process amqtt broker did not start")

    def stop() -> None:
        fut = asyncio.run_coroutine_threadsafe(holder["broker"].shutdown(), loop)
        fut.result(10)
        loop.call_soon_threadsafe(loop.stop)
        thread.join(10)

    return stop


class BrokerProcess:
    """A broker on a fixed loopback port that can be stopped and started again (fault tests)."""

    def __init__(self, folder: Path, port: int | None = None) -> None:
        self.folder = folder
        self.port = port or free_port()
        self.exe = find_mosquitto()
        forced = os.environ.get("MOCAPREC_TEST_BROKER")
        if self.exe is None or forced == "amqtt":
            if os.environ.get("CI", "").lower() == "true":
                pytest.fail("CI=true but mosquitto is not installed (apt-get install -y mosquitto)")
            self.exe = None
        self.kind = "mosquitto" if self.exe else "amqtt"
        self._proc = None
        self._stop_amqtt = None

    @property
    def broker(self) -> Broker:
        return Broker("127.0.0.1", self.port, self.kind)

    def start(self) -> None:
        if self.exe is None:
            self._stop_amqtt = _start_amqtt(self.port)  # listening once it returns
            return
        conf = self.folder / "mosquitto.conf"
        conf.write_text(
            f"listener {self.port} 127.0.0.1\n"
            "allow_anonymous true\n"
            "set_tcp_nodelay true\n"
            "persistence false\n"
            "max_queued_messages 10000\n"
            f"log_dest file {self.folder / 'mosquitto.log'}\n"
        )
        self._proc = subprocess.Popen(
            [self.exe, "-c", str(conf)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
        )
        try:
            _wait_for_port(self.port)
        except RuntimeError:
            self._proc.kill()
            err = self._proc.stderr.read().decode(errors="replace") if self._proc.stderr else ""
            raise RuntimeError(f"mosquitto did not start: {err}") from None

    def stop(self) -> None:
        if self._stop_amqtt is not None:
            self._stop_amqtt()
            self._stop_amqtt = None
        proc, self._proc = self._proc, None
        if proc is None:
            return
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        if proc.stderr:
            proc.stderr.close()


@pytest.fixture(scope="session")
def mqtt_broker(tmp_path_factory) -> Broker:
    """A real MQTT broker on a free loopback port for the whole test session.

    Mosquitto when it is installed (on PATH or in /usr/sbin); otherwise an
    in-process amqtt broker, so that the suite runs on a fresh machine. Under
    CI (``CI=true``) a missing mosquitto is a failure: CI installs it.
    ``MOCAPREC_TEST_BROKER=amqtt`` forces the fallback (to check it).
    """
    proc = BrokerProcess(tmp_path_factory.mktemp("mosquitto"))
    proc.start()
    yield proc.broker
    proc.stop()


@pytest.fixture
def restartable_broker(tmp_path) -> BrokerProcess:
    """A broker of its own for one test, which the test may stop and start again."""
    proc = BrokerProcess(tmp_path)
    proc.start()
    yield proc
    proc.stop()


# --- a small real library, built once -------------------------------------------------

SMALL_CONTENTS = ("walk", "run", "raise-up-left-hand", "wave-both-hands", "walk-turn-left")


def small_rows(styles: tuple[str, ...] = ("active", "normal"), per: int = 6) -> list[dict]:
    """``per`` dataset-2 clips of each of a few contents and styles."""
    out = []
    for content in SMALL_CONTENTS:
        for style in styles:
            rows = [
                r
                for r in manifest()
                if r["dataset"] == "dataset-2" and r["content"] == content and r["style"] == style
            ]
            out.extend(rows[:per])
    return out


@pytest.fixture(scope="session")
def small_library(tmp_path_factory):
    """(library file, Library) of 60 real clips with a learned tree, each clip's style its
    group (two groups: the confidence calibrated on each against the other)."""
    from mocaprec.engine.library import build_library, save_library
    from mocaprec.engine.training import TrainSettings, train

    lib = build_library([(DATA / r["path"], r["content"], r["style"]) for r in small_rows()])
    lib = train(lib, TrainSettings(pairs=600))
    path = tmp_path_factory.mktemp("lib") / "small.lib"
    save_library(lib, path)
    return path, lib
