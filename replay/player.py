"""BVH files played as live streams, over the same wire the service reads.

A :class:`Track` is one performer's playlist: clips one after another with
continuous frame indices and capture times (``index / fps``), each later clip
moved along the ground so that its root starts where the previous one ended
(a jump of the root would read as a burst of speed). Positions are sent in
metres with Y up, as the wire format says: the file's units are guessed from
its leg length (metres, centimetres, millimetres or inches, whichever makes
the leg nearest 0.85 m) unless given, and a Z-up or X-up capture is rotated.

Pacing: frame k is due at ``start + k / (fps · speed)`` on the monotonic
clock, so lateness never accumulates (a late frame is sent at once and
counted, the next is due on the original schedule). ``speed=0`` sends
without pacing, in order, yielding to the event loop every few frames.
"""

from __future__ import annotations

import asyncio
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mocaprec.engine.bvh import Motion, load_bvh
from mocaprec.engine.clip import clip_features
from mocaprec.engine.errors import MocapError
from mocaprec.engine.keypoints import about_hips, keypoints_of
from mocaprec.engine.session import UNITS
from mocaprec.engine.skeleton import axis_vector
from mocaprec.stream import wire
from mocaprec.stream.client import KEYPOINT_LAYOUT
from mocaprec.stream.clock import REAL_TIME, Clock
from mocaprec.stream.transport import FrameSink

if TYPE_CHECKING:
    pass

TYPICAL_LEG = 0.85  # metres, hip to ankle of an adult


def guess_units(leg_length: float) -> float:
    """Metres per file unit: the common unit that makes ``leg_length`` nearest a typical leg."""
    return min(UNITS.values(), key=lambda u: abs(math.log(leg_length * u / TYPICAL_LEG)))


def rotation_to_y_up(up: np.ndarray) -> np.ndarray:
    """The rotation (3×3, exact for axis vectors) that takes ``up`` to +Y."""
    y = np.array([0.0, 1.0, 0.0])
    up = np.asarray(up, dtype=np.float64)
    if np.allclose(up, y):
        return np.eye(3)
    if np.allclose(up, -y):
        return np.diag([1.0, -1.0, -1.0])
    k = np.cross(up, y)
    k /= np.linalg.norm(k)
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + kx + kx @ kx  # Rodrigues at 90 degrees


#: what a frame is sent as (:class:`ReplaySettings`)
FORMS = ("positions", "joints", "timed", "channels", "keypoints")
#: the leg length (metres) of the keypoints form (its layout: :data:`mocaprec.stream.client.KEYPOINT_LAYOUT`):
#: what a camera app running MediaPipe would send (the ears, whose centre is the head, this
#: apart by its share)
KEYPOINT_LEG = 0.8
#: MediaPipe's world landmarks: y down and z away from the camera (a turn of Y up)
_CAMERA = np.diag([1.0, -1.0, -1.0])


def landmarks(joints: np.ndarray) -> np.ndarray:
    """Frames of model joints ``(n, 16, 3)`` (or one, ``(16, 3)``; metres, Y up) as a pose
    estimator's world landmarks would give them: :data:`KEYPOINT_LAYOUT`'s points
    (:func:`mocaprec.engine.keypoints.keypoints_of`) about the hips' centre, y down."""
    joints = np.asarray(joints, dtype=np.float64)
    many = joints.reshape((-1, *joints.shape[-2:]))
    points = keypoints_of(many, KEYPOINT_LAYOUT, np.array([0.0, 1.0, 0.0]), KEYPOINT_LEG)
    return (about_hips(points, KEYPOINT_LAYOUT) @ _CAMERA.T).reshape(
        joints.shape[:-2] + points.shape[-2:]
    )


#: the forms only OSC carries (an OSC sink sends each by the method of its name)
OSC_ONLY = ("joints", "timed")


@dataclass(frozen=True)
class ReplaySettings:
    """How files are played.

    Attributes:
        speed: playback rate (1 = real time); 0 sends without pacing.
        loop: start the playlist again at its end (times keep increasing).
        fps: resample to this frame rate (frames per second); None keeps the file's.
        form: ``positions`` (16 model joints a message), ``joints`` (the same positions,
            a message per joint: the wire's per-joint form, OSC only), ``timed`` (the
            positions in a bundle whose time tag is the capture time, Unix seconds from
            the start of play; OSC only), ``channels`` (BVH rows, hierarchy first) or
            ``keypoints`` (the positions as a camera app's pose landmarks, :func:`landmarks`:
            the wire's keypoints form).
        start, end: seconds of each file to play (None: from the start / to the end).
        units: metres per file unit; None guesses from the leg length.
        stitch: move each later clip of a playlist to where the previous one ended.
        as_captured: send the files' frames as they are (positions forms): no side
            exchange for knees bending backwards, no root motion for a capture in place.
    """

    speed: float = 1.0
    loop: bool = False
    fps: float | None = None
    form: str = "positions"
    start: float | None = None
    end: float | None = None
    units: float | None = None
    stitch: bool = True
    as_captured: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed) and self.speed >= 0):
            raise ValueError(f"speed must be >= 0, got {self.speed}")
        if self.fps is not None and not self.fps > 0:
            raise ValueError(f"fps must be > 0, got {self.fps}")
        if self.form not in FORMS:
            raise ValueError(f"form must be one of {', '.join(FORMS)}, got {self.form!r}")
        for name in ("start", "end"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise ValueError(f"--{name} must be a time >= 0 s, got {value}")
        if self.start is not None and self.end is not None and self.end <= self.start:
            raise ValueError("--end must come after --start")


@dataclass(eq=False)
class Clip:
    """One file ready to send: ``frames`` are model positions (metres, Y up) or channel rows;
    ``points`` the keypoints form's landmarks of those frames (made once a file: a frame at
    a time in Python, they cost the replay of many performers more than the sending)."""

    path: str
    fps: float
    frames: np.ndarray
    hierarchy: str = ""
    root_channels: tuple[int, int, int] | None = None  # Xposition, Yposition, Zposition columns
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    points: np.ndarray | None = None

    @property
    def duration(self) -> float:
        return len(self.frames) / self.fps


def _resample(values: np.ndarray, fps: float, target: float, linear: bool) -> np.ndarray:
    n = values.shape[0]
    if n < 2 or target == fps:
        return values
    times = np.arange(0.0, (n - 1) / fps + 1e-9, 1.0 / target)
    x = times * fps
    if not linear:  # channel rows hold angles: interpolating across a wrap would be wrong
        return values[np.minimum(np.rint(x).astype(np.int64), n - 1)]
    lo = np.minimum(np.floor(x).astype(np.int64), n - 2)
    frac = (x - lo).reshape((-1,) + (1,) * (values.ndim - 1))
    return values[lo] * (1 - frac) + values[lo + 1] * frac


def prepare(motion: Motion, settings: ReplaySettings) -> Clip:
    """Cut, convert and resample one loaded file as ``settings`` ask."""
    fps = motion.fps
    first = 0 if settings.start is None else max(0, round(settings.start * fps))
    last = (
        motion.n_frames if settings.end is None else min(motion.n_frames, round(settings.end * fps))
    )
    if first >= last:
        raise ValueError(f"{motion.source}: nothing to play between --start and --end")
    feats = clip_features(motion, as_captured=settings.as_captured)
    target = settings.fps or fps
    if settings.form != "channels":  # model positions
        # the leg length in file units (from the offsets, else the posed frames)
        units = settings.units or guess_units(feats.body.scale)
        rot = rotation_to_y_up(axis_vector(feats.up_axis))
        pos = feats.model_positions[first:last] * units
        if not np.array_equal(rot, np.eye(3)):
            pos = pos @ rot.T
        pos = _resample(pos, fps, target, True)
        points = landmarks(pos) if settings.form == "keypoints" else None
        return Clip(str(motion.source), target, pos, points=points)
    rows = motion.channels[first:last]
    root = motion.hierarchy.channels[0]
    cols: tuple[int, int, int] | None = None
    names = [c.lower() for c in root]
    if all(f"{a}position" in names for a in "xyz"):
        base = int(motion.hierarchy.channel_start[0])
        x, y, z = (base + names.index(f"{a}position") for a in "xyz")
        cols = (x, y, z)
    return Clip(
        str(motion.source),
        target,
        _resample(rows, fps, target, False),
        motion.hierarchy.text,
        cols,
        axis_vector(feats.up_axis),
    )


def load_clips(
    paths: Sequence[str | Path], settings: ReplaySettings, report: Callable[[str], None]
) -> list[Clip]:
    """Load what loads; report each file that does not (with the loader's error)."""
    out = []
    for p in paths:
        try:
            out.append(prepare(load_bvh(p), settings))
        except (MocapError, OSError, ValueError) as exc:
            report(f"mocaprec replay: skipped {p}: {exc}")
    return out


def _ground(vec: np.ndarray, up: np.ndarray) -> np.ndarray:
    return vec - np.dot(vec, up) * up


class Track:
    """One performer's playlist as a sequence of frames with continuous times."""

    def __init__(self, performer: str, clips: list[Clip], settings: ReplaySettings) -> None:
        if not clips:
            raise ValueError(f"{performer}: nothing to play")
        fps = {round(c.fps, 6) for c in clips}
        if len(fps) > 1:
            raise ValueError(
                f"{performer}: the files of one playlist need one frame rate, got {sorted(fps)} "
                "(resample with --fps)"
            )
        if settings.form == "channels" and len({c.hierarchy for c in clips}) > 1:
            raise ValueError(f"{performer}: channels playlists need one skeleton for all files")
        self.performer = wire.check_performer(performer)
        self.clips = clips
        self.settings = settings
        self.fps = clips[0].fps
        self.frames_per_pass = sum(len(c.frames) for c in clips)
        #: (start frame, clip path) of each clip in one pass
        self.segments: list[tuple[int, str]] = []

    def frames(self):
        """Yield ``(index, t, values)`` forever with ``loop``, else once through the playlist."""
        index = 0
        prev_end = None  # root of the last frame sent, after its clip's shift
        while True:
            for clip in self.clips:
                frames = clip.frames
                shift = np.zeros(3)
                if self.settings.stitch and prev_end is not None:
                    shift = _ground(prev_end - self._root(clip, frames[0]), clip.up)
                moved = bool(shift.any())
                if len(self.segments) < len(self.clips):
                    self.segments.append((index, clip.path))
                # landmarks are about the hips: where a clip is moved to does not change them
                sent = frames if clip.points is None else clip.points
                for row in sent:
                    if moved and clip.points is None:
                        row = self._shifted(clip, row, shift)
                    yield index, index / self.fps, row
                    index += 1
                prev_end = self._root(clip, frames[-1]) + shift
            if not self.settings.loop:
                return

    def _shifted(self, clip: Clip, row: np.ndarray, shift: np.ndarray) -> np.ndarray:
        if self.settings.form != "channels":
            return row + shift
        row = row.copy()
        if clip.root_channels is not None:
            row[list(clip.root_channels)] += shift
        return row

    def _root(self, clip: Clip, row: np.ndarray) -> np.ndarray:
        if self.settings.form != "channels":
            return np.asarray(row[0], dtype=np.float64)
        if clip.root_channels is None:
            return np.zeros(3)
        return np.asarray(row[list(clip.root_channels)], dtype=np.float64)


@dataclass
class Progress:
    """What a play loop has done so far (read by the progress line)."""

    frames: int = 0
    late: int = 0
    t: float = 0.0
    started: float = field(default_factory=time.monotonic)


LATE = 0.5  # frame periods behind schedule that count a frame as late
ANNOUNCE_EVERY = 1.0  # seconds between hierarchy announcements over OSC (UDP may lose one)


async def play(
    track: Track,
    sink: FrameSink,
    progress: Progress | None = None,
    stop: asyncio.Event | None = None,
    clock: Clock = REAL_TIME,
) -> Progress:
    """Send the track's frames through ``sink`` on schedule (frame k due ``k / (fps ·
    speed)`` seconds after the start on ``clock``; a frame sent more than :data:`LATE`
    periods after its time is counted late, and the next ones keep their own times, so
    lateness does not accumulate); return what was sent."""
    progress = progress or Progress()
    s = track.settings
    if s.form in OSC_ONLY and not hasattr(sink, s.form):
        raise ValueError(
            f"{track.performer}: form {s.form} is an OSC form; "
            f"{type(sink).__name__} sends positions or channels"
        )
    channels = s.form == "channels"
    period = 1.0 / (track.fps * s.speed) if s.speed > 0 else 0.0
    epoch = time.time()  # the timed form's capture times: Unix seconds from now on
    start = clock.now()
    progress.started = start
    next_announce = start
    for index, t, row in track.frames():
        if stop is not None and stop.is_set():
            break
        if channels and clock.now() >= next_announce:
            await sink.hierarchy(track.performer, track.clips[0].hierarchy)
            # MQTT keeps it (retained); over UDP one announcement may be lost
            next_announce = (
                math.inf
                if getattr(sink, "retains_hierarchy", False)
                else clock.now() + ANNOUNCE_EVERY
            )
        if period:
            due = start + progress.frames * period
            wait = due - clock.now()
            if wait > 0:
                await clock.sleep(wait)
            elif -wait > LATE * period:
                progress.late += 1
        elif progress.frames % 64 == 63:
            await asyncio.sleep(0)
        if channels:
            await sink.channels(track.performer, t, index, row)
        elif s.form == "keypoints":
            await sink.keypoints(track.performer, t, index, row)  # the clip's landmarks
        elif s.form in OSC_ONLY:  # a form of the sink's own (checked above): by its name
            when = epoch + t if s.form == "timed" else t
            await getattr(sink, s.form)(track.performer, when, index, row)
        else:
            await sink.frame(track.performer, t, index, row)
        progress.frames += 1
        progress.t = t
    return progress


def progress_line(tracks: list[Track], progresses: list[Progress], now: float) -> str:
    frames = sum(p.frames for p in progresses)
    late = sum(p.late for p in progresses)
    elapsed = max(1e-9, now - min(p.started for p in progresses))
    t = max(p.t for p in progresses)
    return f"\r  {t:7.2f} s  frame {frames:>7}  {frames / elapsed:8.1f} frames/s  late {late}"


async def replay(
    tracks: list[Track],
    sink: FrameSink,
    *,
    show_progress: bool = True,
    stop: asyncio.Event | None = None,
    out=sys.stderr,
    clock: Clock = REAL_TIME,
) -> list[Progress]:
    """Play every track at once through one sink (on ``clock``, see :func:`play`); a
    progress line on ``out`` twice a second."""
    progresses = [Progress(started=clock.now()) for _ in tracks]
    jobs = [
        asyncio.create_task(play(tr, sink, pr, stop, clock))
        for tr, pr in zip(tracks, progresses, strict=True)
    ]
    ticker = None
    if show_progress:

        async def tick() -> None:
            while True:
                await clock.sleep(0.5)
                out.write(progress_line(tracks, progresses, clock.now()))
                out.flush()

        ticker = asyncio.create_task(tick())
    try:
        await asyncio.gather(*jobs)
    finally:
        if ticker is not None:
            ticker.cancel()
            out.write(progress_line(tracks, progresses, clock.now()) + "\n")
            out.flush()
        for j in jobs:
            j.cancel()
    return progresses
