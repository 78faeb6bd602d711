"""One performer's online session: frames in, labels and window queries out, and the
match document of a window's query (:func:`window_document`).

Pure and synchronous (no sockets, no asyncio), so that it can be tested frame
by frame and reused by any transport. Per frame, in capture time:

1. ordering: a frame whose capture time is not after the previous one is a
   duplicate (same time) or out of order, dropped and counted; a frame more
   than ``gap`` seconds away from the previous one, ahead or behind, is held
   apart: if the next frame goes on from the previous one it was a glitch of
   the sender's clock (dropped, counted in ``glitch`` ahead or ``out_of_order``
   behind); once :data:`REANCHOR` such frames go on from each other, the
   sender's clock has moved (a pause, a restarted sender) and the features start
   afresh on them (a *reset*); each reset doubles the frames the next needs, up to
   :data:`REANCHOR_MOST`, so that a sender spoofing the name cannot reset it at will. A joint the sender lost (NaN) keeps its last
   position for up to ``hold`` seconds. A frame whose joints are all in one
   place (an uncalibrated suit's zeros) or whose legs are shorter than
   :data:`SHORTEST_LEG` of the measured leg length is ``degenerate``, dropped;
2. the first two frames give the frame rate and the leg length and the
   features start; after ``probe_frames`` frames the median interval and
   leg length confirm them (or, after a frame lost among the first two,
   start the features afresh on the right rate); frames faster than
   :data:`MAX_FPS` are refused (``rate``), so that no sender's clock sizes a ring;
3. codes (:class:`mocaprec.engine.online.OnlineCodes`, identical to the batch path),
   rule labels with hysteresis
   (:class:`mocaprec.engine.semantics.SemanticLabeler`): a label is emitted on change
   and repeated every ``label_repeat`` seconds;
4. every ``hop`` seconds, once ``window`` seconds of frames are there (and
   ``phase`` seconds more: the recognizer gives sessions that start together
   different phases, so that their queries do not all fall due in one tick),
   the codes of the last ``window`` seconds become a :class:`WindowQuery`
   (the next one due computed from the first, never stepped to in a loop),
   the same sequences :func:`mocaprec.engine.library.clip_sequences` cuts offline from
   a clip (``mocaprec query --start --end``; the windows are
   :func:`mocaprec.engine.windows.window_ranges` of the same phase);
5. with ``keyspaces`` on, each joint's new keyspace, once it has lasted ε, is
   a :class:`KeyspaceChange` (the absorbed keyspaces of the batch path, one
   by one: the first starts at the session's first frame);
6. until the frames have said how they were captured, those since the last
   look are looked at with a window query, a history ring apart: knees bending
   backwards mean left and right are exchanged (a left-handed sender, say
   Unity's coordinates, or sides named from the viewer's side;
   :func:`mocaprec.engine.skeleton.knees_bend_backwards`), feet sliding under a still
   root a capture in place (a treadmill, an animation without root motion;
   :mod:`mocaprec.engine.root_motion`: frame to frame, or under jitter over the support
   phases of every look so far, their sums kept). The session then takes every frame so adjusted,
   as files are read, its features started afresh on the history ring's frames
   adjusted; counted in ``sides_swapped`` and ``in_place``;
7. with ``poses`` on, the pose in the figure's frame at most that many times a second of
   capture time (a :class:`PoseChange`, for a live view such as the board).
"""

from __future__ import annotations

import itertools
import logging
import math
import statistics
from dataclasses import dataclass

import numpy as np

from mocaprec.engine.errors import MocapError
from mocaprec.engine.features import BodyParams, PartitionScheme
from mocaprec.engine.library import Library, element_sequences
from mocaprec.engine.motion import stored_motion
from mocaprec.engine.online import KeyspaceChanges, OnlineCodes
from mocaprec.engine.pose import pose_view
from mocaprec.engine.retrieval import MODES, default_mode, query
from mocaprec.engine.root_motion import RootTravel, looks_in_place, root_still
from mocaprec.engine.semantics import (
    RuleSettings,
    SemanticLabeler,
    arm_heights,
    query_rule,
    rises_of,
)
from mocaprec.engine.skeleton import (
    MIRROR,
    MODEL_JOINTS,
    N_MODEL,
    axis_vector,
    detect_up_axis,
    frame_leg_length,
    knee_bends,
    leg_length_from_positions,
    sides_exchanged,
)
from mocaprec.engine.windows import WINDOW_HOP, WINDOW_SECONDS

__all__ = [
    "MAX_FPS",
    "MODES",
    "REANCHOR",
    "SHORTEST_LEG",
    "UNITS",
    "KeyspaceChange",
    "LabelChange",
    "Session",
    "SessionSettings",
    "WindowQuery",
    "metres_per_unit",
    "window_document",
]

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}  # metres per unit

#: frames held apart by a jump of the sender's clock that, going on from each other, move the
#: session to the new time (fewer are a glitch, dropped)
REANCHOR = 3
#: after each move to a new time, the next needs twice as many frames, up to this many; every
#: :data:`REANCHOR_DECAY` frames on one time halve it again. A sender that spoofs a live
#: performer's name with bursts of frames on another clock moves the session once or twice,
#: then its bursts are glitches (it reset a session 38 times in 30 s with every burst)
REANCHOR_MOST = 48
REANCHOR_DECAY = 1800
#: frames per second above which a sender's rate is refused: rings are sized by the rate
MAX_FPS = 1000.0
#: poses a second at most (a figure drawn at a screen's rate needs no more)
MAX_POSES = 60.0
#: a frame whose longer leg is shorter than this share of the measured leg length is degenerate
SHORTEST_LEG = 0.25

log = logging.getLogger("mocaprec.session")
_MIRROR = np.asarray(MIRROR, dtype=np.int64)


#: metres per unit taken at most and at least: a kilometre, a micrometre
UNIT_RANGE = (1e-6, 1e3)


def metres_per_unit(text: str) -> float:
    """``m``, ``cm``, ``mm``, ``in`` or a number of metres per unit (within
    :data:`UNIT_RANGE`); ``ValueError`` says which."""
    if text in UNITS:
        return UNITS[text]
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    low, high = UNIT_RANGE
    if not (math.isfinite(value) and low <= value <= high):
        raise ValueError(
            f"units must be m, cm, mm, in or metres per unit ({low:g} to {high:g}), got {text!r}"
        )
    return value


@dataclass(frozen=True)
class SessionSettings:
    """How the service treats every performer's stream.

    Attributes:
        window: seconds of frames in a nearest-clip query.
        hop: seconds of capture time between two queries (a session's first comes its
            ``phase`` after its first full window).
        top: nearest clips reported per query.
        mode: ``cascade`` (the paper's), ``exact`` or ``all`` (mocaprec.engine.retrieval);
            None: the cascade, or exact for a library with no learned tree
            (:func:`mocaprec.engine.retrieval.default_mode`, resolved by the recognizer).
        gap: a jump of more than this many seconds in capture time resets the
            session's features and window (a dropped frame or two does not).
        timeout: seconds without any frame (wall clock) after which a
            performer is closed and reported ``lost``.
        queue: frames held per performer before the oldest are dropped.
        fps: the senders' frame rate in frames per second; None measures it
            from the first frames' capture times.
        units: metres per unit of incoming positions (0.01 for centimetres).
        up: the up axis of incoming positions (wire format: ``+y``); None finds it
            from the ``probe_frames`` (the mean root→head direction, as files), so a
            sender of a Z-up capture's coordinates is read upright too (the features
            start on +y and start afresh if the probe finds another axis).
        label_repeat: seconds of capture time between repeats of an unchanged label.
        probe_frames: frames that measure the rate and the leg length.
        hold: seconds of capture time a joint the sender lost (NaN: occluded,
            out of a camera's view) keeps its last position; a frame with a
            joint lost longer, or before any frame gave it, is dropped
            (``counts["lost_joint"]``; held frames are ``counts["held"]``).
        as_sent: take the frames as they are sent: no looks at how they were captured
            (sides exchanged for knees bending backwards, root motion for a capture in place).
        keyspaces: report each joint's keyspace changes (:class:`KeyspaceChange`);
            off by default: 16 joints change a few times a second each, which
            is many more messages than labels.
        poses: the performer's pose (:class:`PoseChange`, for a live view such as the
            board) this many times a second of capture time at most, whatever the frame
            rate in; 0 (the default) none. At most :data:`MAX_POSES`.
    """

    window: float = WINDOW_SECONDS
    hop: float = WINDOW_HOP
    top: int = 5
    mode: str | None = None
    gap: float = 0.5
    timeout: float = 3.0
    queue: int = 1024
    fps: float | None = None
    units: float = 1.0
    up: str | None = None
    label_repeat: float = 1.0
    probe_frames: int = 8
    keyspaces: bool = False
    hold: float = 1.0
    as_sent: bool = False
    poses: float = 0.0

    def __post_init__(self) -> None:
        for name in ("window", "hop", "gap", "timeout", "units", "label_repeat", "hold"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v}")
        if self.fps is not None and not (math.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"fps must be > 0 frames per second, got {self.fps}")
        if self.mode is not None and self.mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        for name, least in (("top", 1), ("queue", 1), ("probe_frames", 2)):
            if getattr(self, name) < least:
                raise ValueError(f"{name} must be >= {least}, got {getattr(self, name)}")
        if self.up is not None:
            axis_vector(self.up)
        if not (math.isfinite(self.poses) and 0 <= self.poses <= MAX_POSES):
            raise ValueError(f"poses must be 0 to {MAX_POSES} a second, got {self.poses}")


@dataclass(frozen=True, eq=False)
class WindowQuery:
    """The last ``window`` seconds of one performer, ready for the library.

    ``codes`` are the window's codes ``(frames, 16)``; :meth:`sequences` makes
    the 16 element sequences of them (in the query worker, not on the frame
    path); ``first_frame``/``last_frame``
    the sender's frame indices and ``start``/``t`` the capture times of the
    window's first and last frames; ``session_frame`` is the session frame
    number of the first frame (since the last reset), so that
    ``first / fps`` is where the same window starts in a replayed clip.
    """

    performer: str
    t: float
    start: float
    first_frame: int
    last_frame: int
    session_frame: int
    frames: int
    fps: float
    min_frames: int
    codes: np.ndarray
    #: each hand's height over its shoulder, a row a frame (:func:`mocaprec.engine.semantics.arm_heights`),
    #: and the leg length: what :meth:`hand_rises` measures
    arm_heights: np.ndarray | None = None
    scale: float = 1.0
    #: the window's model positions ``(frames, 16, 3)`` and the up axis: what :meth:`motion`
    #: makes the motion features of
    positions: np.ndarray | None = None
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)

    def motion(self) -> np.ndarray | None:
        """The window's motion features (:func:`mocaprec.engine.motion.stored_motion`), made in the query
        worker as the sequences are."""
        if self.positions is None:
            return None
        return stored_motion(self.positions, self.up, self.scale, self.fps)

    def hand_rises(self) -> tuple[float, float] | None:
        """The window's :func:`mocaprec.engine.semantics.hand_rises` (what a raise label needs), made in
        the query worker as the sequences are, not on the frame path."""
        if self.arm_heights is None:
            return None
        return rises_of(self.arm_heights, self.scale)

    def sequences(self) -> list[np.ndarray]:
        """The window's 16 element sequences (as :func:`mocaprec.engine.library.clip_sequences` cuts them)."""
        return element_sequences(self.codes, self.fps, self.min_frames)


@dataclass(frozen=True)
class KeyspaceChange:
    """A joint entered a new keyspace: its space ``code`` (front 8, left 4, high 2, far 1)
    since capture time ``start``, the sender's frame ``frame``; ``t`` is the capture time of
    the frame that confirmed it (ε later: a shorter run is space noise, no change)."""

    performer: str
    t: float
    joint: str
    code: int
    start: float
    frame: int


@dataclass(frozen=True, eq=False)
class PoseChange:
    """The performer's pose at capture time ``t`` (the sender's frame ``frame``): the 16
    joints in the figure's frame (:func:`mocaprec.engine.pose.pose_view`: about the root,
    ``y`` up, heading-aligned, in leg lengths), ``(16, 3)`` float32."""

    performer: str
    t: float
    frame: int
    joints: np.ndarray


@dataclass(frozen=True)
class LabelChange:
    """A rule label at capture time ``t``; ``repeat`` when it did not change."""

    performer: str
    t: float
    label: str
    confidence: float
    repeat: bool


class Session:
    """Online features, labels and window queries of one performer.

    ``scale`` is the leg length in the units of the frames when known (the
    channels form knows it from the hierarchy's offsets, as offline); else
    it is measured from the first frames. ``phase`` (seconds, in ``[0, hop)``) delays the
    first window query after the first full window; then one every ``hop``.
    """

    def __init__(
        self,
        performer: str,
        settings: SessionSettings | None = None,
        scheme: PartitionScheme | None = None,
        rules: RuleSettings | None = None,
        *,
        scale: float | None = None,
        up: str | None = None,
        phase: float = 0.0,
    ) -> None:
        self.performer = performer
        self.settings = settings or SessionSettings()
        if not (math.isfinite(phase) and 0.0 <= phase < self.settings.hop):
            raise ValueError(
                f"phase must be in [0, hop = {self.settings.hop}) seconds, got {phase}"
            )
        self._phase = float(phase)
        self.scheme = scheme or PartitionScheme()
        self.rules = rules or RuleSettings()
        self._scale = scale
        self._up = up or self.settings.up
        self.body: BodyParams | None = None
        self.counts = {"frames": 0, "duplicate": 0, "out_of_order": 0, "glitch": 0, "resets": 0,
                       "labels": 0, "held": 0, "lost_joint": 0, "degenerate": 0, "rate": 0,
                       "sides_swapped": 0, "in_place": 0}  # fmt: skip
        self.label = "unknown"
        self.confidence = 0.0
        self._last_t = -math.inf
        self._pose_period = 1.0 / self.settings.poses if self.settings.poses else 0.0
        self._next_pose = -math.inf
        self._gap = self.settings.gap
        self._apart: list[tuple[float, int, np.ndarray]] = []  # frames after a jump (REANCHOR)
        self._reanchor = REANCHOR  # frames that move the session to a new time, now
        self._steady = 0  # frames on one time since the last move (while _reanchor is raised)
        # a frame's longer leg below this is degenerate: all joints in one place until measured
        self._least_leg = 0.0
        self._repeat = self.settings.label_repeat - 1e-9
        self._probe: list[tuple[float, int, np.ndarray]] | None = []
        # the probe's positions, a row a frame: measured where they lie, no copy and no stack
        self._probe_pos = np.empty((self.settings.probe_frames, N_MODEL, 3))
        self._probe_changes: set = set()  # keyspace changes sent before the probe confirmed
        self._online: OnlineCodes | None = None
        self._holding = False  # some joint is held (lost by the sender)
        self._lost_since = np.full(N_MODEL, math.nan)  # capture time each held joint was lost
        # how the frames were captured, None until the looks decide (:meth:`_look`)
        self._exchanged: bool | None = None  # sides exchanged
        self._in_place: bool | None = None  # feet sliding under a still root
        self._knees = [0, 0]  # knees seen bent forward and backward, until the sides are decided
        self._phases = np.zeros(6)  # support phases seen, until in place is decided (phase_sums)
        self._travel: RootTravel | None = None

    # -- what the session has found ------------------------------------------------------

    @property
    def sides_exchanged(self) -> bool | None:
        """Whether the sender's left and right are exchanged (a mirrored capture); None
        until the knees have said (and always with ``as_sent``)."""
        return self._exchanged

    @property
    def in_place(self) -> bool | None:
        """Whether the capture steps in place (feet sliding under a still root); None until
        the support phases have said (and always with ``as_sent``)."""
        return self._in_place

    @property
    def last_t(self) -> float:
        """The capture time of the last frame taken, seconds (``-inf`` before any, and after a
        reset)."""
        return self._last_t

    @property
    def frames_since_start(self) -> int:
        """Frames the features have taken since they last started (afresh after a reset, a
        jump, or frames adjusted once the sides or the in-place capture are found)."""
        return self._n if self._online is not None else 0

    @property
    def history_frames(self) -> int:
        """Frames the online features keep to restart on (0 before they start)."""
        return self._online.history if self._online is not None else 0

    def recent_positions(self) -> np.ndarray:
        """The model positions of the features' history ring, oldest first (as adjusted)."""
        return self._online.recent() if self._online is not None else np.empty((0, N_MODEL, 3))

    def window_times(self) -> np.ndarray:
        """Capture times (s) of the frames in the window's ring, oldest first (fewer than a
        window's until it fills; none before the features start)."""
        if self._online is None:
            return np.empty(0)
        w, n = self.window_frames, self._n
        if n < w:
            return self._times[:n].copy()
        return np.roll(self._times, -(n % w))

    # -- per frame ------------------------------------------------------------------------

    def push(self, t: float, index: int, joints: np.ndarray, lost: bool = False) -> list:
        """Take one frame ``(16, 3)`` at capture time ``t`` (s); return its outputs.

        ``lost``: some joint is NaN (the sender lost it): it takes its last position,
        for up to ``settings.hold`` seconds.
        """
        if lost or self._holding:
            held = self._hold(t, joints, lost)
            if held is None:
                return []
            joints = held
        last = self._last_t
        if self._probe is None and last < t <= last + self._gap and not self._apart:
            # the steady state, first
            if not frame_leg_length(joints) >= self._least_leg:  # NaN too
                self.counts["degenerate"] += 1
                return []
            self._last_t = t
            self.counts["frames"] += 1
            if self._reanchor > REANCHOR:
                self._calm()
            out: list = []
            self._frame(t, index, joints, out)
            return out
        if abs(t - last) > self._gap and last != -math.inf:
            return self._jumped(t, index, joints)
        if not self._admitted(t, last, joints):
            return []
        self._last_t = t
        self.counts["frames"] += 1
        return self._probed(t, index, joints)

    def _admitted(self, t: float, last: float, joints: np.ndarray) -> bool:
        """Whether a frame off the steady path is taken; what it is not, counted."""
        if self._apart:  # the frames after a jump were a glitch: the clock goes on from before
            for pt, _, _ in self._apart:
                self.counts["glitch" if pt > last else "out_of_order"] += 1
            self._apart = []
        if t <= last:
            self.counts["duplicate" if t == last else "out_of_order"] += 1
            return False
        if not frame_leg_length(joints) > self._least_leg:
            self.counts["degenerate"] += 1
            return False
        return True

    def _probed(self, t: float, index: int, joints: np.ndarray) -> list:
        """A taken frame while the body may still be measured: the first frames start the
        features, the first ``probe_frames`` confirm the rate and the leg length."""
        out: list = []
        probing = self._probe
        if probing is not None:
            row = self._probe_pos[len(probing)]
            row[:] = joints
            probing.append((t, index, row))
        if self.body is None:
            # Start on the second frame (one interval), so that many performers
            # starting together do not all start at once on their 8th frame;
            # the first probe_frames confirm the rate and the leg length below.
            assert probing is not None  # no body yet: the frames are probed
            if len(probing) < 2:
                return out
            body = self._measure_or_restart(probing)
            if body is None:
                return out
            self.body = body
            self._start()
            for pt, pi, pj in probing:
                self._frame(pt, pi, pj, out)
            return out
        self._frame(t, index, joints, out)
        if probing is not None and len(probing) >= self.settings.probe_frames:
            self._probe = None
            self._confirm(probing, out)
        return out

    def _confirm(self, probe: list, out: list) -> None:
        """The probe's frames measured again: a body other than the one the session started
        on (e.g. a frame lost between the first two) starts it afresh on the probe's frames,
        their outputs added to ``out`` but for the keyspace changes already said."""
        body = self._measure_or_restart(probe)
        if body is None:
            return
        assert self.body is not None  # started on the probe's second frame
        if not self._same_body(self.body, body):
            self.counts["resets"] += 1
            self.body = body
            self._start()
            replayed: list = []
            for pt, pi, pj in probe:
                self._frame(pt, pi, pj, replayed)
            sent = self._probe_changes  # not twice what the first start found already
            for o in replayed:
                if not (isinstance(o, KeyspaceChange) and (o.joint, o.code, o.frame) in sent):
                    out.append(o)
        self._probe_changes = set()

    def _jumped(self, t: float, index: int, joints: np.ndarray) -> list:
        """A frame more than ``gap`` from the last one: held apart until :data:`REANCHOR` frames
        going on from each other move the session to the new time (see the module docstring)."""
        if np.isnan(joints).any() or not frame_leg_length(joints) > self._least_leg:
            self.counts["lost_joint" if np.isnan(joints).any() else "degenerate"] += 1
            return []  # nothing to hold a lost joint from on a new time
        apart = self._apart
        if apart and not (apart[-1][0] < t <= apart[-1][0] + self._gap):
            for pt, _, _ in apart:  # those did not go on: a glitch each
                self.counts["glitch" if pt > self._last_t else "out_of_order"] += 1
            apart.clear()
        apart.append((t, index, np.array(joints, dtype=np.float64)))
        if len(apart) < self._reanchor:
            return []
        self._apart = []
        self._restart()
        out: list = []
        for pt, pi, pj in apart:
            out.extend(Session.push(self, pt, pi, pj))  # already adjusted as the looks found
        return out

    @property
    def apart(self) -> int:
        """Frames held apart after a jump of the sender's clock, neither taken nor dropped
        yet: a frame in is taken, dropped and counted, or one of these."""
        return len(self._apart)

    def _calm(self) -> None:
        """One more frame on the session's time: every :data:`REANCHOR_DECAY` of them halve
        the frames a move to a new time needs, down to :data:`REANCHOR`."""
        self._steady += 1
        if self._steady >= REANCHOR_DECAY:
            self._steady = 0
            self._reanchor = max(REANCHOR, self._reanchor // 2)

    def _restart(self) -> None:
        """Start afresh at the next frame: the features (a reset), or the probe before them.
        A reset doubles the frames the next one needs (:data:`REANCHOR_MOST`)."""
        self._last_t = -math.inf
        if self.body is not None:
            self.counts["resets"] += 1
            self._reanchor = min(REANCHOR_MOST, 2 * self._reanchor)
            self._steady = 0
            self._start()
        else:
            self._probe = []

    def _measure_or_restart(self, probe: list) -> BodyParams | None:
        """:meth:`_measure`, or None with the probe started afresh on frames it cannot measure
        (counted ``rate`` or ``degenerate``), so that the next good frames calibrate."""
        try:
            body = self._measure(probe)
        except (MocapError, ValueError):
            body = None
        if body is not None and body.fps <= MAX_FPS:
            self._least_leg = SHORTEST_LEG * body.scale
            return body
        self.counts["degenerate" if body is None else "rate"] += len(probe)
        self.counts["frames"] -= len(probe)
        self.body = None
        self._online = None
        self._probe = []
        self._least_leg = 0.0
        self._last_t = -math.inf
        return None

    def _hold(self, t: float, joints: np.ndarray, lost: bool) -> np.ndarray | None:
        """The frame with each lost joint at its last position, or None to drop it."""
        since = self._lost_since
        if not lost:  # every joint is back
            since[:] = math.nan
            self._holding = False
            return joints
        if t <= self._last_t:
            return joints  # a duplicate or out of order: push drops and counts it
        gone = np.isnan(joints).any(axis=1)
        since[~gone] = math.nan
        since[gone & np.isnan(since)] = t
        self._holding = True
        last = self._last_frame()
        # nothing to hold from: no frame yet, or the last before a gap that restarts the features
        if (
            last is None
            or t - self._last_t > self.settings.gap
            or t - np.nanmin(since) > self.settings.hold
        ):
            self.counts["lost_joint"] += 1
            return None
        self.counts["held"] += 1
        held = np.array(joints, dtype=np.float64)
        held[gone] = last[gone]
        return held

    def _last_frame(self) -> np.ndarray | None:
        """The positions of the last frame taken since the features started, or None."""
        if self._probe:
            return self._probe[-1][2]
        if self._online is not None and self._online.n_frames:
            return self._online.last_frame()
        return None

    @staticmethod
    def _same_body(a: BodyParams, b: BodyParams) -> bool:
        return (
            math.isclose(a.fps, b.fps, rel_tol=0.01)
            and math.isclose(a.scale, b.scale, rel_tol=0.01)
            and a.up == b.up
        )

    def _measure(self, probe: list) -> BodyParams:
        """Frame rate (median interval) and leg length of the first frames."""
        times = [p[0] for p in probe]
        fps = self.settings.fps or 1.0 / statistics.median(
            b - a for a, b in itertools.pairwise(times)
        )
        frames = self._probe_pos[: len(probe)]  # the probe's rows, in order
        scale = self._scale or leg_length_from_positions(frames)
        confirming = len(probe) >= self.settings.probe_frames
        # the features start on the wire format's +y; the probe's frames confirm the axis (a
        # start of 32 performers in one tick is no place for a detection each)
        up = self._up or (detect_up_axis(frames) if confirming else "+y")
        if self._up is None and up != "+y":
            log.warning(
                "%s: the frames stand along %s (root to head), not the wire format's +y: read "
                "so (--up sets the axis)",
                self.performer,
                up,
            )
        x, y, z = (float(v) for v in axis_vector(up))
        return BodyParams((x, y, z), scale, fps)

    def _start(self) -> None:
        body = self.body
        assert body is not None
        self._online = OnlineCodes(self.scheme, body)
        self.min_frames = self.scheme.noise_frames(body.fps)
        self._labeler = SemanticLabeler(body.fps, self.min_frames, self.rules)
        self.window_frames = max(2, round(self.settings.window * body.fps))
        w = self.window_frames
        self._codes = np.zeros((w, N_MODEL), dtype=np.uint8)
        self._positions = np.zeros((w, N_MODEL, 3), dtype=np.float64)  # for the hands' rise
        self._times = np.zeros(w, dtype=np.float64)
        self._index = np.zeros(w, dtype=np.int64)
        self._n = 0
        self._first_query = math.nan  # capture time the first window query is due at
        self._queries = 0  # window queries due since it, that one included
        self._label_sent = -math.inf
        self._changes = KeyspaceChanges(self.min_frames) if self.settings.keyspaces else None
        self._first = (0.0, 0)  # capture time and index of the first frame, set on it
        self._seen = 0  # frames looked at (:meth:`_look`), since the start

    def _frame(self, t: float, index: int, joints: np.ndarray, out: list) -> None:
        k = self._n % self.window_frames
        labeler = self._labeler
        # the wire decoder checked the frame; one compiled call writes the codes to both rings
        self._online.push_into(joints, self._codes, k, labeler.ring, labeler.next_row)  # type: ignore[union-attr]  # started
        self._times[k] = t
        self._index[k] = index
        self._positions[k] = joints
        self._n += 1
        if self._changes is not None:
            self._keyspace_changes(t, index, k, out)
        change = labeler.push_written()
        if change is not None:
            self.label, self.confidence = change
            self.counts["labels"] += 1
            self._label_sent = t
            out.append(LabelChange(self.performer, t, self.label, self.confidence, False))
        elif t - self._label_sent >= self._repeat:
            self.confidence = self._labeler.confidence
            self._label_sent = t
            out.append(LabelChange(self.performer, t, self.label, self.confidence, True))
        if self._pose_period and t >= self._next_pose - 1e-6:  # a frame time's rounding
            due = self._next_pose + self._pose_period  # on the poses' own grid of times
            self._next_pose = due if due > t else t + self._pose_period
            body = self.body
            assert body is not None  # frames are taken once the body is known
            out.append(PoseChange(self.performer, t, index, pose_view(joints, body.up, body.scale)))
        if self._n < self.window_frames:
            return
        if self._queries == 0 and math.isnan(self._first_query):  # the first full window:
            self._first_query = t + self._phase  # due now, or a phase on
        # the queries are due every hop from the first: counted from it, not stepped to (no
        # loop runs as many times as a sender's clock says, however it jumps)
        since = t - self._first_query + 1e-9
        if since >= self._queries * self.settings.hop:
            out.append(self._window_query())
            self._queries = math.floor(since / self.settings.hop) + 1
            if self._looking() and self._n - self._seen >= self._online.history:  # type: ignore[union-attr]
                self._look(index, out)  # with the window queries, a ring apart: off the frame path

    def _looking(self) -> bool:
        """Whether the frames have yet to say how they were captured (and may be asked)."""
        return not self.settings.as_sent and (self._exchanged is None or self._in_place is None)

    def _look(self, index: int, out: list) -> None:
        """Look at the frames since the last look (as many as the history ring holds), until
        they have said how they were captured: knees bending backwards (sides exchanged),
        and feet sliding under a still root (in place). Once either is found, take the frames
        so adjusted from now on, the features started afresh on the history ring's frames
        adjusted (their outputs into ``out``), so that the labels need not wait as long."""
        online, body = self._online, self.body
        assert online is not None and body is not None  # a started session looks
        recent = online.recent()
        frames = recent[len(recent) - min(self._n - self._seen, len(recent)) :]
        self._seen = self._n
        adjust = []
        news = []  # what this look found: the ring's frames already carry what earlier ones did
        if self._exchanged is None:
            forward, backward = knee_bends(frames, body.up, body.scale)
            self._knees[0] += forward
            self._knees[1] += backward
            self._exchanged = sides_exchanged(*self._knees)
            if self._exchanged:
                news.append("sides")
                adjust.append(
                    "the knees bend backwards with the sides as sent (left-handed coordinates, "
                    "or left and right named from the viewer's side): left and right exchanged"
                )
                self.counts["sides_swapped"] = 1
        still = False  # the root's height never changes either (frames centred on it)
        if self._in_place is None:
            # frame to frame first; under jitter those say nothing, the phases seen so far may
            self._in_place = looks_in_place(frames, body.up, body.scale, body.fps, self._phases)
            if self._in_place:
                still = root_still(frames, body.up, body.scale)
                adjust.append(
                    "captured in place (the feet slide under a still root"
                    + (", whose height never changes either" if still else "")
                    + "): the body moved as the supporting foot steps"
                )
                self.counts["in_place"] = 1
                news.append("travel")
        if adjust:
            log.warning("%s: %s, after frame %d", self.performer, "; ".join(adjust), index)
            # an instance attribute before the class's method: the sessions captured as
            # they are sent pay nothing per frame for this
            self.push = self._push_adjusted  # type: ignore[method-assign]
            m = min(len(recent), self.window_frames)  # the times ring holds a window
            first = len(recent) - m
            kept = [(first + k, (self._n - m + k) % self.window_frames) for k in range(m)]
            replay = [
                (float(self._times[r]), int(self._index[r]), recent[k].copy()) for k, r in kept
            ]
            if "sides" in news and self._travel is not None:
                self._travel.exchange_sides()  # it travels already: its feet change names
            travel = self._travel
            if "travel" in news:  # frames centred on the root: their height from the feet too
                travel = self._travel = RootTravel(body.up, body.scale, still)
            self._start()
            for t, i, frame in replay:
                if "sides" in news:
                    frame = frame[_MIRROR]
                if travel is not None and "travel" in news:
                    frame = travel.add(frame)
                self._frame(t, i, frame, out)

    def _push_adjusted(self, t: float, index: int, joints: np.ndarray, lost: bool = False) -> list:
        """:meth:`push` of the frame with its sides exchanged and moved by the root travel, as
        the looks found."""
        return Session.push(self, t, index, self._adjusted(joints), lost)

    def _adjusted(self, joints: np.ndarray) -> np.ndarray:
        if self._exchanged:
            joints = joints[_MIRROR]
        if self._travel is not None:
            joints = self._travel.add(joints)
        return joints

    def _keyspace_changes(self, t: float, index: int, k: int, out: list) -> None:
        if self._n == 1:
            self._first = (t, index)  # where the first keyspace starts, whenever confirmed
        w = self.window_frames
        for j, code, start in self._changes.push(self._codes[k]).tolist():  # type: ignore[union-attr]
            back = self._n - 1 - start  # frames before this one
            if start == 0:
                at, frame = self._first
            elif back < w:  # still in the window's rings
                at, frame = float(self._times[start % w]), int(self._index[start % w])
            else:  # a window shorter than ε
                at, frame = t - back / self.body.fps, index - back  # type: ignore[union-attr]
            out.append(KeyspaceChange(self.performer, t, MODEL_JOINTS[j], code, at, frame))
            if self._probe is not None:
                self._probe_changes.add((MODEL_JOINTS[j], code, frame))

    def _window_query(self) -> WindowQuery:
        body = self.body
        assert body is not None  # a started session queries
        w = self.window_frames
        k = self._n % w
        order = np.concatenate([np.arange(k, w), np.arange(0, k)])
        return WindowQuery(
            self.performer,
            float(self._times[order[-1]]),
            float(self._times[order[0]]),
            int(self._index[order[0]]),
            int(self._index[order[-1]]),
            self._n - w,
            w,
            body.fps,
            self.min_frames,
            self._codes[order],
            arm_heights(self._positions, body.up)[order],
            body.scale,
            self._positions[order],
            body.up,
        )


def window_document(library: Library, settings: SessionSettings, wq: WindowQuery) -> dict:
    """Query the library with a window; the match document published for it.

    The window's rule label uses the default rules, whatever rules the live labels
    use: the library's clip rule labels were made with them, so the two compare.
    """
    rule = query_rule(wq.codes, wq.fps, wq.min_frames)
    result = query(
        library,
        wq.sequences(),
        top=settings.top,
        mode=settings.mode or default_mode(library),
        rule=rule,
        hand_rises=wq.hand_rises(),
        motion=wq.motion(),
    )
    return {
        "t": wq.t,
        "window": {
            "start": wq.start,
            "end": wq.t,
            "frames": wq.frames,
            "first_frame": wq.first_frame,
            "last_frame": wq.last_frame,
            "session_frame": wq.session_frame,
            "fps": wq.fps,
        },
        "knn": {"label": result.label, "confidence": round(result.confidence, 6)},
        "matches": [
            {"clip": m.id, "label": m.label, "distance": m.distance} | library.where(m.clip)
            for m in result.matches
        ],
        "stats": {
            k: v
            for k, v in result.stats.to_dict().items()
            if isinstance(v, int | float | str | list) and k != "mode"
        },
    }
