"""The recognizer: many performers' sessions behind bounded queues, as an async context manager.

::

    async with Recognizer(library, SessionSettings()) as rec:
        rec.feed(Frame("alice", t, index, joints))   # from any transport, never blocks
        async for event in rec.events():  # LabelEvent, MatchEvent, StateEvent, KeyspaceChange
            ...

Frames go into one bounded queue per performer; when it is full the oldest
frame is dropped and counted. A task drains the queues a few frames per
performer at a time, yielding to the event loop in between so sockets keep
being read. Window queries run in a worker thread (the numba kernels release
the GIL), at most one per performer at a time: a query that comes due while
the previous one still runs is skipped and counted, so a slow query never
stalls frame intake. Sessions get their window queries' phases in turn (the
golden ratio's steps over the hop: :data:`PHASE_STEP`), so that performers who
start together, as the actors of one capture system do, do not all come due in
one tick every hop, queued behind each other in the worker. Every event stream
(:meth:`events`) has its own bounded queue; a consumer that falls behind loses
its oldest events, counted. A performer silent past the timeout is lost; the
snapshot keeps the totals of the last :data:`MAX_LOST` lost ones. At most
``max_performers`` (:data:`MAX_PERFORMERS`) are live at once, so that a sender of ever
new names cannot grow the service: a new name then takes the place of the performer
seen least recently, if that one has been silent for :data:`EVICT_SILENCE` s (counted
``evicted``, :data:`EVICT_RATE` a second at most), else its frames are refused and
counted (``refused``). A query worker process that dies (killed, out of
memory) is started again after a backoff (:data:`RESTART_BACKOFF`), counted in
the snapshot's ``worker``; the worker ends itself when this process dies.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import functools
import logging
import multiprocessing
import multiprocessing.connection
import os
import sys
import threading
import time
from collections import Counter, deque
from collections.abc import AsyncIterator, Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple

import numpy as np

from mocaprec.engine.bvh import parse_hierarchy
from mocaprec.engine.errors import LibraryError, MocapError, SkeletonError
from mocaprec.engine.features import PartitionScheme
from mocaprec.engine.index import open_library
from mocaprec.engine.library import Library, LibraryFile
from mocaprec.engine.online import ChannelPositions
from mocaprec.engine.printable import printable
from mocaprec.engine.retrieval import default_mode, query
from mocaprec.engine.root_motion import RootTravel
from mocaprec.engine.semantics import RuleSettings
from mocaprec.engine.session import (
    KeyspaceChange,
    LabelChange,
    PoseChange,
    Session,
    SessionSettings,
    WindowQuery,
    window_document,
)
from mocaprec.engine.skeleton import N_MODEL, leg_length_of, map_hierarchy
from mocaprec.stream import wire
from mocaprec.stream.clock import REAL_TIME, Clock
from mocaprec.stream.wire import Channels, Frame, Hierarchy, WireError, check_performer, validated

#: sessions closed, and seconds at least, between two returns of freed memory to the system
#: (:func:`release_freed_memory`)
TRIM_AFTER = 64
TRIM_PERIOD = 10.0


def release_freed_memory() -> None:
    """Give the C heap's free pages back to the system (glibc's ``malloc_trim``; nothing
    elsewhere). A flood of short-lived names leaves its sessions' arrays freed but held by
    the allocator, so that the process's memory stays at its high-water mark; the soak of
    ``benchmarks/bench_hostile.py --soak`` measures what is held over time."""
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


@functools.cache
def _malloc_trim() -> Callable[[int], int] | None:
    try:
        return ctypes.CDLL("libc.so.6").malloc_trim
    except (OSError, AttributeError):
        return None


#: characters of a sender's text at most in one log line (the rest cut, its length said)
LOG_TEXT = 300

log = logging.getLogger("mocaprec.recognizer")

BATCH = 16  # frames per performer per turn of the drain loop
#: the share of the hop each new session's window phase moves on by (the golden ratio's
#: fractional part: the first n phases split the hop into gaps of at most three sizes)
PHASE_STEP = (5**0.5 - 1) / 2
# The query thread holds the GIL between its kernels; with the default 5 ms
# switch interval a frame could wait that long behind it (p99 frame-to-label
# was 19 ms at 32 performers). 0.5 ms keeps intake responsive.
SWITCH_INTERVAL = 0.0005  # seconds


@contextlib.contextmanager
def quick_thread_switches(seconds: float = SWITCH_INTERVAL) -> Iterator[None]:
    """The interpreter switching threads at least every ``seconds`` while the block runs,
    then as before: a process-wide choice for a program that serves (``mocaprec serve``,
    the demo), not one a library makes for its caller."""
    before = sys.getswitchinterval()
    sys.setswitchinterval(min(before, seconds))
    try:
        yield
    finally:
        sys.setswitchinterval(before)


# A standing body (metres, Y up) that walks forward: loads the per-frame kernels at start.
_STANDING = np.array(
    [
        [0, 1.0, 0], [0, 1.3, 0], [0, 1.5, 0], [0, 1.65, 0],
        [0.2, 1.45, 0], [0.25, 1.2, 0], [0.3, 0.95, 0],
        [-0.2, 1.45, 0], [-0.25, 1.2, 0], [-0.3, 0.95, 0],
        [0.1, 0.95, 0], [0.1, 0.5, 0], [0.1, 0.08, 0],
        [-0.1, 0.95, 0], [-0.1, 0.5, 0], [-0.1, 0.08, 0],
    ],
    dtype=np.float64,
)  # fmt: skip
PERCENTILES = (50, 90, 99)
#: lost performers whose counters the snapshot keeps (``label: "lost"``); past it the
#: longest lost one's counters and empty queue go (up to 2,000 query times each, ~64 kB):
#: a service that sees ever new performer names over its life stays bounded
MAX_LOST = 1000
#: performers live at once by default (``--max-performers``): past it new names are refused
MAX_PERFORMERS = 256
#: seconds of silence after which a live performer gives its place to a new one when the
#: service holds ``max_performers`` (the least recently seen first); a capture stream sends
#: every 8 to 33 ms
EVICT_SILENCE = 0.5
#: performers put out for new ones per second at most (and as many at once): names that
#: send a few frames each and go cannot turn sessions over faster than this
EVICT_RATE = 10.0
#: seconds before a dead query worker is started again, doubling to the second after each
#: restart that did not answer a query (a worker that dies as it starts is not a busy loop)
RESTART_BACKOFF = (0.5, 30.0)
#: seconds between two log lines of refused performers (counted every time)
REFUSED_LOG_PERIOD = 10.0
#: a session's counters of frames it did not take, by reason (a health event's ``dropped``)
DROPPED = ("duplicate", "out_of_order", "glitch", "lost_joint", "degenerate", "rate")


@dataclass(frozen=True)
class LabelEvent:
    """A rule label (on change, or repeated); ``arrived`` is when its frame came in, on the recognizer's clock."""

    performer: str
    t: float
    label: str
    confidence: float
    repeat: bool
    arrived: float


class NearClip(NamedTuple):
    """A library clip near a live window: its id, label, ranked distance, and where it is
    (its ``source`` file and the ``start`` of its first frame there, s)."""

    clip: str
    label: str
    distance: float
    source: str
    start: float


@dataclass(frozen=True)
class MatchEvent:
    """The result of one window query: ``doc`` is the JSON document published over MQTT
    (:func:`window_document`); :attr:`label`, :attr:`confidence` and :attr:`nearest` read
    it typed."""

    performer: str
    t: float
    doc: dict
    arrived: float

    @property
    def label(self) -> str:
        """The label of the window's nearest clips with the rules (``unknown`` where none)."""
        return str(self.doc["knn"]["label"])

    @property
    def confidence(self) -> float:
        """The label's confidence, a probability where the library is calibrated."""
        return float(self.doc["knn"]["confidence"])

    @property
    def nearest(self) -> list[NearClip]:
        """The nearest library clips, nearest first."""
        return [
            NearClip(m["clip"], m["label"], m["distance"], m.get("source", ""), m.get("start", 0.0))
            for m in self.doc["matches"]
        ]


@dataclass(frozen=True)
class StateEvent:
    """A performer became ``active`` (first frame) or ``lost`` (silent past the timeout, or shutdown)."""

    performer: str
    state: str


#: what :meth:`Recognizer.events` yields
@dataclass(frozen=True)
class HealthEvent:
    """How one active performer's stream is doing, once a second of the recognizer's clock
    while poses are on (a live view: ``SessionSettings.poses``): ``fps`` frames in over
    the last second, its totals (``frames_in``, ``frames`` taken, ``dropped``: not taken,
    by any reason, ``queued``), and the service's: ``refused`` performers, the query
    ``worker`` (``up``, ``down``, or ``none`` without a library)."""

    performer: str
    fps: float
    frames_in: int
    frames: int
    dropped: int
    queued: int
    refused: int
    worker: str


Event = LabelEvent | MatchEvent | StateEvent | KeyspaceChange | PoseChange | HealthEvent


@dataclass
class PerformerStats:
    """One performer's totals; ``counts`` and ``query_ms`` are kept from its session when it
    is lost (why its frames were dropped is not lost with it), its query times then let go."""

    frames_in: int = 0
    dropped_queue: int = 0
    queries: int = 0
    queries_skipped: int = 0
    query_seconds: deque = field(default_factory=lambda: deque(maxlen=2000))
    counts: dict = field(default_factory=dict)
    query_ms: dict = field(default_factory=dict)


class _Channels:
    """A performer's announced hierarchy: channel rows → model positions."""

    def __init__(self, text: str, performer: str) -> None:
        self.text = text
        self.hierarchy, _ = parse_hierarchy(text, f"hierarchy of {performer}")
        h = self.hierarchy
        self.smap = map_hierarchy(h.names, h.parents, h.is_end_site)
        #: channel rows to model positions: the code the online-equals-batch tests cover
        self.positions = ChannelPositions(h, self.smap).positions
        try:
            self.scale: float | None = leg_length_of(h, self.smap)
        except SkeletonError:
            self.scale = None  # OFFSETs of zero (bones in position channels): from the frames


# --- the query worker (a process by default; the same functions serve a thread) -----------

_WORKER: dict = {}


def _process_context() -> multiprocessing.context.BaseContext:
    # forkserver: the worker does not inherit this process's threads and event loop
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")


def _worker_init(library: Library | tuple[LibraryFile, bool], settings: SessionSettings) -> None:
    if isinstance(library, tuple):  # the service's library file (and its index), opened here
        source, indexed = library
        library = open_library(source.path)
        if library.cache.get("file") != source or ("index" in library.cache) != indexed:
            raise LibraryError(f"{source.path}: the library changed since the service read it")
    _WORKER["library"] = library
    _WORKER["settings"] = settings
    parent = multiprocessing.parent_process()
    if parent is not None:  # a worker process: it must not outlive the service (a SIGKILL)
        threading.Thread(
            target=_exit_with, args=(parent.sentinel,), name="mocaprec-parent", daemon=True
        ).start()


def _exit_with(sentinel: int) -> None:
    """End this process once the parent's sentinel says it is gone (a pipe only it held
    open); its executor's queues would keep the worker waiting for ever."""
    multiprocessing.connection.wait([sentinel])
    os._exit(0)


def _worker_warm() -> int:
    """The worker's first query, made before any window's; its process id."""
    lib, s = _WORKER["library"], _WORKER["settings"]
    lib.rule_labels  # noqa: B018  # made once, here rather than on the first window
    if len(lib):
        seqs = [lib.sequence(j, 0) for j in range(N_MODEL)]
        # the motion stage's kernel and summaries made here too, not on the first window
        motion = lib.motion.entry(0) if lib.motion is not None else None
        query(lib, seqs, top=s.top, mode=s.mode, motion=motion)
        if s.mode == "cascade":  # the rules' second search is exact (mocaprec.engine.retrieval)
            query(lib, seqs, top=s.top, mode="exact", motion=motion)
    return os.getpid()


def _worker_query(wq: WindowQuery) -> dict:
    return window_document(_WORKER["library"], _WORKER["settings"], wq)


class Recognizer:
    """Sessions for every performer that sends frames; see the module docstring.

    ``library`` may be None: then only rule labels are produced. ``workers``:
    window queries run in a ``thread`` (the default) or a separate
    ``process``: no GIL shared with frame intake, and a second core does the
    DTW (``mocaprec serve`` uses it; a script that asks for it needs the usual
    ``if __name__ == "__main__":`` guard of multiprocessing). ``clock``
    (:class:`mocaprec.stream.clock.Clock`) times arrivals (the events' ``arrived``), the
    performers' timeouts, the log rate limits, and sleeps the watcher's looks and a dead
    worker's back-off: a test steps a :class:`~mocaprec.stream.clock.SteppedClock`.
    """

    def __init__(
        self,
        library: Library | None = None,
        settings: SessionSettings | None = None,
        *,
        scheme: PartitionScheme | None = None,
        rules: RuleSettings | None = None,
        event_queue: int = 4096,
        workers: str = "thread",
        max_performers: int = MAX_PERFORMERS,
        clock: Clock = REAL_TIME,
    ) -> None:
        if workers not in ("process", "thread"):
            raise ValueError(f"workers must be process or thread, got {workers!r}")
        if max_performers < 1:
            raise ValueError(f"max_performers must be >= 1, got {max_performers}")
        self.workers = workers
        self.max_performers = max_performers
        self._clock = clock
        #: performers put out for a new one, the service being full (:meth:`_evict_quietest`)
        self.evicted = 0
        self._evictions, self._evicted_at = EVICT_RATE, 0.0  # a bucket of EVICT_RATE a second
        self._ended, self._trimmed_at = 0, 0.0  # sessions closed since the heap was trimmed
        #: frames of performers refused past ``max_performers``
        self.refused = 0
        self.worker_restarts = 0
        self._restarting = False
        self._backoff = RESTART_BACKOFF[0]
        self.library = library
        self.settings = settings or SessionSettings()
        if self.settings.mode is None:  # what the library can do: the cascade needs a tree
            mode = default_mode(library) if library is not None else "cascade"
            self.settings = replace(self.settings, mode=mode)
        self._units = self.settings.units
        if library is not None:
            scheme = scheme or library.scheme
            if self.settings.mode == "cascade" and library.model is None:
                raise ValueError("the cascade needs a library with a learned tree")
        self.scheme = scheme or PartitionScheme()
        self.rules = rules or RuleSettings()
        self.sessions: dict[str, Session] = {}
        self._started = 0  # sessions made: the next one's window phase
        self.stats: dict[str, PerformerStats] = {}
        self._lost: dict[str, None] = {}  # lost performers, longest lost first (MAX_LOST)
        self.malformed: Counter = Counter()
        self._event_queue = event_queue
        self._queues: dict[str, deque] = {}
        self._ready: deque[str] = deque()
        self._channels: dict[str, _Channels] = {}
        self._last_seen: dict[str, float] = {}
        self._inflight: set[str] = set()
        self._subscribers: list[_EventStream] = []
        self._wake = asyncio.Event()
        self._tasks: list[asyncio.Task] = []
        self._executor: ThreadPoolExecutor | ProcessPoolExecutor | None = None
        #: the query worker's process id while one is up (``workers="process"``), for an
        #: operator's tools: a restarted worker has a new one
        self.worker_pid: int | None = None
        self._log_times: dict[str, float] = {}
        self._closed = False
        #: CPU seconds spent turning queued frames into labels and queries (benchmarks read it)
        self.work_seconds = 0.0
        self._health_at = clock.now()
        self._health_frames: dict[str, int] = {}  # frames in at the last health event
        #: turns of the frame path that took frames (a burst is taken in few, not one a frame)
        self.batches = 0

    # -- lifecycle ------------------------------------------------------------------------

    async def __aenter__(self) -> Recognizer:
        self._loop = asyncio.get_running_loop()
        warm = Session("warm-up", self.settings, self.scheme, self.rules)
        for i in range(warm.settings.probe_frames + 4):
            warm.push(i / 120, i, _STANDING + np.array([0.0, 0.0, 0.01 * i]))
        # the looks at how frames were captured first run with a window query, seconds in,
        # for every performer that started together: load their kernels here, not in that tick
        warm._look(0, [])
        RootTravel(np.array([0.0, 1.0, 0.0]), 1.0).add(_STANDING)  # a capture in place's steps
        if self.library is not None:
            self._executor = await self._start_worker()
        self._tasks = [
            asyncio.create_task(self._drain(), name="mocaprec-drain"),
            asyncio.create_task(self._watch(), name="mocaprec-timeouts"),
        ]
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def _start_worker(self) -> ThreadPoolExecutor | ProcessPoolExecutor:
        assert self.library is not None  # a worker only for a library's queries
        if self.workers == "process":
            # a library as read from its file is opened there by the worker (its mapped pages
            # shared; a million segments took seconds to pickle, and twice the memory)
            source = self.library.cache.get("file")
            payload: Library | tuple[LibraryFile, bool] = (
                (source, "index" in self.library.cache)
                if source is not None and source.current()
                else self.library
            )
            executor: ThreadPoolExecutor | ProcessPoolExecutor = ProcessPoolExecutor(
                max_workers=1,
                mp_context=_process_context(),
                initializer=_worker_init,
                initargs=(payload, self.settings),
            )
        else:
            executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mocaprec-query")
            _worker_init(self.library, self.settings)
        # The first query loads (or compiles) the numba kernels: seconds, not
        # milliseconds. Pay it here rather than on a performer's first window.
        pid = await self._loop.run_in_executor(executor, _worker_warm)
        self.worker_pid = pid if self.workers == "process" else None
        return executor

    def _worker_died(self) -> None:
        """The worker process is gone: queries are skipped (counted) until a new one is up."""
        if self._restarting or self._closed:
            return
        self._restarting = True
        self.worker_pid = None
        broken, self._executor = self._executor, None
        if broken is not None:
            broken.shutdown(wait=False, cancel_futures=True)
        delay = self._backoff
        self._backoff = min(delay * 2, RESTART_BACKOFF[1])
        log.error("the query worker died: starting another in %.1f s", delay)
        self._tasks.append(asyncio.create_task(self._restart(delay), name="mocaprec-restart"))

    async def _restart(self, delay: float) -> None:
        await self._clock.sleep(delay)
        while not self._closed:
            try:
                executor = await self._start_worker()
            except Exception as exc:  # a supervisor: whatever stopped it, try again later
                delay = self._backoff
                self._backoff = min(delay * 2, RESTART_BACKOFF[1])
                log.error("the query worker did not start (%s): again in %.1f s", exc, delay)
                await self._clock.sleep(delay)
                continue
            if self._closed:
                executor.shutdown(wait=False, cancel_futures=True)
                return
            self._executor = executor
            self.worker_restarts += 1
            self._restarting = False
            log.warning("query worker started again (%d restarts)", self.worker_restarts)
            return

    async def close(self) -> None:
        """Process what is queued, close every session (``lost``), stop the worker."""
        if self._closed:
            return
        self._closed = True
        self._process_all()
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await t
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
        await asyncio.sleep(0)  # let finished queries deliver their events
        for performer in list(self.sessions):
            self._close_session(performer)
        for s in self._subscribers:
            s.close()

    # -- input ----------------------------------------------------------------------------

    def feed(self, packet: wire.Packet) -> None:
        """Take one decoded packet (:class:`Frame`, :class:`Channels`, :class:`Hierarchy`)."""
        now = self._clock.now()
        if isinstance(packet, Hierarchy):
            if not (isinstance(packet.performer, str) and isinstance(packet.text, str)):
                self.bad_packet(
                    "hierarchy", f"{packet.performer!r}: a hierarchy needs a name and a text"
                )
                return
            try:
                check_performer(packet.performer)
            except WireError as exc:
                self.bad_packet(exc.reason, str(exc))
                return
            known = self._channels.get(packet.performer)
            if known is not None and known.text == packet.text:
                return  # announced again (senders repeat it over UDP)
            if known is None and not self._room_for_hierarchy():
                self._refuse(packet.performer)
                return
            try:
                self._channels[packet.performer] = _Channels(packet.text, packet.performer)
            except (MocapError, ValueError, RecursionError) as exc:
                self.bad_packet("hierarchy", str(exc))
            return
        if not isinstance(packet, Frame | Channels):
            self.bad_packet("unknown", f"not a frame: {type(packet).__name__}")
            return
        if not packet.checked:  # from the Python API, not from a decoder
            try:
                packet = validated(packet)
            except WireError as exc:
                self.bad_packet(exc.reason, str(exc))
                return
        p = packet.performer
        if (
            p not in self._last_seen
            and len(self._last_seen) >= self.max_performers
            and not self._evict_quietest(now)
        ):
            self._refuse(p)
            return
        q = self._queues.get(p)
        if q is None:
            q = self._queues[p] = deque(maxlen=self.settings.queue)
            self.stats.setdefault(p, PerformerStats())
        st = self.stats[p]
        st.frames_in += 1
        if not q:
            self._ready.append(p)  # performers with frames waiting, so draining is O(waiting)
        elif len(q) == q.maxlen:
            st.dropped_queue += 1
        q.append((packet, now))
        seen = self._last_seen
        if p in seen:  # most recent last: the least recent is the first (_evict_quietest)
            del seen[p]
        seen[p] = now
        self._wake.set()

    def _evict_quietest(self, now: float) -> bool:
        """Make room for a new performer, the service being full: the live performer seen
        least recently goes (said ``lost``, its queued frames dropped, counted ``evicted``)
        if it has been silent for :data:`EVICT_SILENCE` s, at most :data:`EVICT_RATE` a
        second. So names that send a frame a second cannot hold the cap against a performer
        who streams, none that streams is put out, and names that come and go cannot turn
        sessions over faster than the rate."""
        quietest = next(iter(self._last_seen))
        if now - self._last_seen[quietest] < EVICT_SILENCE:
            return False
        self._evictions = min(EVICT_RATE, self._evictions + (now - self._evicted_at) * EVICT_RATE)
        self._evicted_at = now
        if self._evictions < 1:
            return False
        self._evictions -= 1
        q = self._queues.get(quietest)
        if q:
            self.stats[quietest].dropped_queue += len(q)
            q.clear()
        self.evicted += 1
        self._close_session(quietest)
        return True

    def _refuse(self, p: str) -> None:
        self.refused += 1
        now = self._clock.now()
        if now - self._log_times.get("refused", -1e9) >= REFUSED_LOG_PERIOD:
            self._log_times["refused"] = now
            log.warning(
                "%d performers live, the most taken (--max-performers): frames of %s and any "
                "other new name refused (%d so far)", self.max_performers, p, self.refused,
            )  # fmt: skip

    def bad_packet(self, reason: str, message: str) -> None:
        """Count a malformed packet by reason; log it at most once a second per reason, the
        sender's text in it escaped and cut (:func:`mocaprec.engine.printable.printable`): an address
        holding a newline cannot forge a log line, nor a 20 KB name make a 20 KB one."""
        self.malformed[reason] += 1
        now = self._clock.now()
        if now - self._log_times.get(reason, -1e9) >= 1.0:
            self._log_times[reason] = now
            log.warning(
                "malformed packet (%s, %d so far): %s",
                printable(reason),
                self.malformed[reason],
                printable(message, LOG_TEXT),
            )

    def _room_for_hierarchy(self) -> bool:
        """Whether another performer's hierarchy may be kept: as many as there may be live and
        lost performers; past that the oldest of a performer not live goes."""
        if len(self._channels) < self.max_performers + MAX_LOST:
            return True
        old = next((p for p in self._channels if p not in self._last_seen), None)
        if old is None:
            return False
        del self._channels[old]
        return True

    # -- output ---------------------------------------------------------------------------

    def events(self, maxsize: int | None = None) -> AsyncIterator[Event]:
        """A new stream of every event from now on (each stream has its own bounded queue)."""
        s = _EventStream(self, maxsize or self._event_queue)
        self._subscribers.append(s)
        return s

    def _emit(self, event: Event) -> None:
        for s in self._subscribers:
            s.put(event)

    # -- work -----------------------------------------------------------------------------

    async def _drain(self) -> None:
        while True:
            await self._wake.wait()
            self._wake.clear()
            while self._process_some():
                await asyncio.sleep(0)

    def _process_all(self) -> None:
        while self._process_some():
            pass

    def _process_some(self) -> bool:
        """Up to BATCH frames of every performer with frames waiting; False when all are empty."""
        ready = self._ready
        if not ready:
            return False
        started = time.thread_time()  # CPU time: a preempted process is not slower code
        self.batches += 1
        for _ in range(len(ready)):  # each performer with frames waiting, once, round robin
            p = ready.popleft()
            q = self._queues[p]
            try:
                for _ in range(min(BATCH, len(q))):
                    packet, arrived = q.popleft()
                    self._process(packet, arrived)
            except Exception as exc:  # a bug must not end intake for every performer
                self.bad_packet("internal", f"{p}: {exc!r}")
            if q:
                ready.append(p)
        self.work_seconds += time.thread_time() - started
        return True

    def _session(self, p: str, packet: wire.Packet) -> Session:
        s = self.sessions.get(p)
        if s is not None:
            return s
        kwargs: dict[str, Any] = {}
        if isinstance(packet, Channels):
            ch = self._channels[p]
            kwargs = {"scale": ch.scale}  # the up axis: the session's probe, as for positions
        # a phase over the hop a session: any number of them spread about evenly
        phase = (self._started * PHASE_STEP) % 1.0 * self.settings.hop
        if phase >= self.settings.hop:  # a product that rounded up to the hop: the same slot
            phase = 0.0
        self._started += 1
        self._lost.pop(p, None)
        s = self.sessions[p] = Session(
            p, self.settings, self.scheme, self.rules, phase=phase, **kwargs
        )
        self._emit(StateEvent(p, "active"))
        return s

    def _process(self, packet: Frame | Channels, arrived: float) -> None:
        p = packet.performer
        if type(packet) is Frame and self._units == 1.0:  # the common case first
            session = self.sessions.get(p) or self._session(p, packet)
            if packet.lost:
                self._push_lost(session, packet, packet.joints, arrived)
                return
            outs = session.push(packet.t, packet.index, packet.joints)
            if outs:
                self._deliver(p, outs, arrived)
            return
        if isinstance(packet, Channels):
            ch = self._channels.get(p)
            if ch is None:
                self.bad_packet("no_hierarchy", f"{p}: channels before a hierarchy was announced")
                return
            try:
                joints = ch.positions(packet.values)
            except ValueError as exc:
                self.bad_packet("arguments", f"{p}: frame {packet.index}: {exc}")
                return
        else:
            joints = (
                packet.joints * self.settings.units if self.settings.units != 1.0 else packet.joints
            )
        session = self._session(p, packet)
        if type(packet) is Frame and packet.lost:
            self._push_lost(session, packet, joints, arrived)
            return
        self._deliver(p, session.push(packet.t, packet.index, joints), arrived)

    def _push_lost(
        self, session: Session, packet: Frame, joints: np.ndarray, arrived: float
    ) -> None:
        """A frame with a joint the sender lost: held by the session, or dropped (logged at
        most once a second per performer, counted in its ``lost_joint``)."""
        before = session.counts["lost_joint"]
        self._deliver(packet.performer, session.push(packet.t, packet.index, joints, True), arrived)
        if session.counts["lost_joint"] > before:
            now = self._clock.now()
            key = f"lost_joint {packet.performer}"
            if now - self._log_times.get(key, -1e9) >= 1.0:
                self._log_times[key] = now
                log.warning(
                    "%s: frame %d dropped: a joint lost (NaN) for more than %g s, or before any "
                    "frame gave it (%d so far)", packet.performer, packet.index,
                    session.settings.hold, session.counts["lost_joint"],
                )  # fmt: skip

    def _deliver(self, p: str, outs: list, arrived: float) -> None:
        for out in outs:
            if isinstance(out, LabelChange):
                self._emit(LabelEvent(p, out.t, out.label, out.confidence, out.repeat, arrived))
            elif isinstance(out, WindowQuery) and self.library is not None:
                self._submit(out, arrived)
            elif isinstance(out, KeyspaceChange | PoseChange):
                self._emit(out)

    def _submit(self, wq: WindowQuery, arrived: float) -> None:
        st = self.stats[wq.performer]
        if wq.performer in self._inflight or self._executor is None:
            st.queries_skipped += 1
            return
        try:
            fut = self._loop.run_in_executor(self._executor, _worker_query, wq)
        except BrokenProcessPool:  # it died between two queries
            st.queries_skipped += 1
            self._worker_died()
            return
        self._inflight.add(wq.performer)
        fut.add_done_callback(lambda f: self._query_done(wq, arrived, f))

    def _query_done(self, wq: WindowQuery, arrived: float, fut: asyncio.Future) -> None:
        self._inflight.discard(wq.performer)
        if fut.cancelled():
            return
        exc = fut.exception()
        if isinstance(exc, BrokenProcessPool):
            if (st := self.stats.get(wq.performer)) is not None:
                st.queries_skipped += 1
            self._worker_died()
            return
        if exc is not None:
            log.error("query of %s failed: %s", wq.performer, exc)
            return
        self._backoff = RESTART_BACKOFF[0]  # a worker that answers: the next death waits least
        doc = fut.result()
        st = self.stats.get(wq.performer)
        if st is not None:
            st.queries += 1
            st.query_seconds.append(doc["stats"].get("seconds", 0.0))
        self._emit(MatchEvent(wq.performer, wq.t, doc, arrived))

    async def _watch(self) -> None:
        period = min(0.25, self.settings.timeout / 4)
        while True:
            await self._clock.sleep(period)
            now = self._clock.now()
            for p, seen in list(self._last_seen.items()):
                if now - seen > self.settings.timeout and not self._queues[p]:
                    self._close_session(p)
            if self.settings.poses and now - self._health_at >= 1.0:
                self._health(now - self._health_at)
                self._health_at = now
            if self._ended >= TRIM_AFTER and now - self._trimmed_at >= TRIM_PERIOD:
                self._ended, self._trimmed_at = 0, now
                release_freed_memory()

    def _health(self, seconds: float) -> None:
        """A :class:`HealthEvent` of every active performer: its rate over ``seconds``."""
        worker = "none" if self.library is None else "up" if self._executor else "down"
        for p in self.sessions:
            st = self.stats[p]
            counts = _counts(self.sessions[p])
            taken = counts["frames"]
            dropped = st.dropped_queue + sum(counts.get(k, 0) for k in DROPPED)
            fps = (st.frames_in - self._health_frames.get(p, st.frames_in)) / max(seconds, 1e-9)
            self._health_frames[p] = st.frames_in
            self._emit(HealthEvent(p, round(fps, 2), st.frames_in, taken, dropped,
                                   len(self._queues.get(p, ())), self.refused, worker))  # fmt: skip
        for p in [p for p in self._health_frames if p not in self.sessions]:
            del self._health_frames[p]

    def _close_session(self, p: str) -> None:
        self._last_seen.pop(p, None)
        session = self.sessions.pop(p, None)
        if session is not None:
            self._ended += 1
            st = self.stats.get(p)
            if st is not None:  # its totals stay; what sized them goes
                st.counts = _added(st.counts, _counts(session))
                st.query_ms = _percentiles(st.query_seconds)
                st.query_seconds = deque(maxlen=st.query_seconds.maxlen)
            self._emit(StateEvent(p, "lost"))
            self._lost[p] = None
            self._forget_lost()

    def _forget_lost(self) -> None:
        """Past :data:`MAX_LOST` lost performers, the longest lost ones' counters, queues and
        log times go. Their announced hierarchies stay (a few kB each): a sender that comes
        back may not announce it again (a retained MQTT message is delivered once)."""
        while len(self._lost) > MAX_LOST:
            p = next(iter(self._lost))
            del self._lost[p]
            if self._queues.get(p):  # frames came in since: about to be active again
                continue
            self._queues.pop(p, None)
            self.stats.pop(p, None)
            self._log_times.pop(f"lost_joint {p}", None)

    # -- reporting ------------------------------------------------------------------------

    async def settled(self) -> None:
        """Return once every frame fed so far is taken and no window query is in flight:
        what an embedder or a test awaits instead of sleeping for a while."""
        while any(self._queues.values()) or self._inflight:
            await asyncio.sleep(0.001)  # frames are taken a batch a loop turn
        await asyncio.sleep(0)  # the last query's events delivered

    @property
    def clock(self) -> Clock:
        """The clock the recognizer keeps (the transports' housekeeping keeps it too)."""
        return self._clock

    def queued(self, performer: str) -> int:
        """Frames of ``performer`` received and not yet processed (at most ``settings.queue``)."""
        q = self._queues.get(performer)
        return len(q) if q else 0

    @property
    def performers(self) -> set[str]:
        """The performers the recognizer holds anything for: a queue, counters or a session."""
        return set(self._queues) | set(self.stats) | set(self.sessions)

    def snapshot(self) -> dict:
        """Counters per performer and malformed packets by reason (the ``--stats`` document)."""
        out: dict = {"performers": {}, "malformed": dict(self.malformed)}
        out["events_dropped"] = sum(s.dropped for s in self._subscribers)
        out["refused"] = self.refused
        out["evicted"] = self.evicted
        out["max_performers"] = self.max_performers
        out["worker"] = {
            "kind": self.workers if self.library is not None else None,
            "up": self._executor is not None,
            "restarts": self.worker_restarts,
        }
        # the live first, then the lost in the order they were lost (the latest last)
        order = [p for p in self.stats if p in self.sessions]
        order += [p for p in self._lost if p in self.stats]
        order += [p for p in self.stats if p not in self.sessions and p not in self._lost]
        for p in order:
            st = self.stats[p]
            session = self.sessions.get(p)
            counts = _added(st.counts, _counts(session)) if session else dict(st.counts)
            out["performers"][p] = {
                "frames_in": st.frames_in,
                "dropped_queue": st.dropped_queue,
                "queued": len(self._queues.get(p, ())),
                **counts,
                "queries": st.queries,
                "queries_skipped": st.queries_skipped,
                "query_ms": _percentiles(st.query_seconds) if session else st.query_ms,
                "label": session.label if session else "lost",
                "state": "active" if session else "lost",
            }
        return out


def _added(a: dict, b: dict) -> dict:
    """Counters summed key by key (a performer's totals over its sessions)."""
    out = {k: a.get(k, 0) + v for k, v in b.items()}
    out.update((k, v) for k, v in a.items() if k not in out)
    return out


def _percentiles(seconds: deque) -> dict:
    qs = np.array(seconds, dtype=np.float64)
    if not qs.size:
        return {}
    return {f"p{q}": round(float(np.percentile(qs, q)) * 1e3, 3) for q in PERCENTILES}


def _counts(session: Session) -> dict[str, int]:
    """A session's counters, with the frames it holds apart (``apart``): every frame in is
    ``dropped_queue``, queued, taken (``frames``), held ``apart`` or dropped by a reason."""
    return {**session.counts, "apart": session.apart}


class _EventStream:
    """One consumer's bounded queue of events; iterate with ``async for``."""

    def __init__(self, rec: Recognizer, maxsize: int) -> None:
        self._rec = rec
        self._q: deque = deque(maxlen=maxsize)
        self._ready = asyncio.Event()
        self._closed = False
        self.dropped = 0

    def put(self, event: Event) -> None:
        if len(self._q) == self._q.maxlen:
            self.dropped += 1
        self._q.append(event)
        self._ready.set()

    def close(self) -> None:
        self._closed = True
        self._ready.set()

    def __aiter__(self) -> _EventStream:
        return self

    async def __anext__(self) -> Event:
        while not self._q:
            if self._closed:
                raise StopAsyncIteration
            self._ready.clear()
            await self._ready.wait()
        return self._q.popleft()
