"""Temporal-spatial features (paper §3.2): four binary rules per joint per frame.

Everything happens in the *body frame* of each frame: origin at the root, ``up``
the capture's up axis, ``left`` the horizontal part of (left hip − right hip),
``forward = left × up``. Distances are in *body units* (leg length), speeds in
body units per second, so nothing depends on centimetres, metres or a skeleton.

For a joint j other than the root (``PartitionScheme`` holds the references):

=========  ===============================================  ==================
bit        rule                                             reference
=========  ===============================================  ==================
front (8)  (p_j − p_root)·forward > m_j                     root
left (4)   (p_j − p_root)·left > m_j                        root
high (2)   (p_j − p_ref)·up > 0                             ``high_ref[j]``
far (1)    |p_j − p_farref| > λ_j · leg length              ``far_ref[j]``, λ_j
=========  ===============================================  ==================

m_j is 0 for the limbs and ``lean_margin`` for the trunk joints (spine, neck,
head), which stand right above the root: without a margin their front and
left bits flicker with every sway; with it they mean "leaning forward/left".

The root cannot be placed relative to itself, so its bits describe its motion
in the body frame of the current frame:

=========  ====================================================================
front (8)  moving forward faster than ``root_forward_speed``
left (4)   turning left faster than ``root_turn_rate``
high (2)   turning right faster than ``root_turn_rate`` (the slot of "high":
           the root has no reference to be above)
far (1)    moving fast: horizontally faster than ``root_fast_speed``
           (running) or upwards faster than ``root_rise_speed`` (a jump)
=========  ====================================================================

Speeds are measured over the last ``root_window`` seconds, the heading
change over the last ``root_turn_window`` seconds, about one stride, so that
the swing of the pelvis with every step cancels. The heading is the hips' and
the shoulders' horizontal directions together (``root_heading``): their
jitter is independent, so camera jitter turns it less, and one raised arm,
which twists the shoulders alone, turns it by half as much. DESIGN.md has high = rising and only left
turns: then a right turn reads as a straight walk, and walk-turn-right clips
were retrieved as walks; rising moved into far, which was set already where
rising mostly was (``benchmarks/root_bits.py``: runs rising on 24 % of frames,
fast on 87 %; dashes 20 % and 99 %; every other Bandai content rising on at
most 3 %, but for one dance clip, 10 %).

space code = 8·front + 4·left + 2·high + far.

All rules look only at the current frame and at most ``root_window`` seconds
back, so the online form gives exactly the batch codes.
Measured on the Bandai dataset-2 walks (31 clips, 5th–95th percentile):
speed 0.84–2.1 leg lengths/s, vertical speed ±0.39, hips' heading rate over 1 s
±0.18 rad/s; runs: speed median 2.8; walk-turn-left heading rate median 0.31
(headings of single frames, before they were averaged).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from mocaprec.engine.kernels import kernel
from mocaprec.engine.skeleton import MODEL_INDEX, MODEL_JOINTS, N_MODEL, _flat

FRONT, LEFT, HIGH, FAR = 8, 4, 2, 1
#: what ``PartitionScheme.root_heading`` may name (index = the kernels' ``shoulders`` flag)
HEADINGS = ("hips", "hips+shoulders")

_DEFAULT_HIGH_REF: tuple[tuple[str, str], ...] = (
    ("spine", "root"),
    ("neck", "spine"),
    ("head", "neck"),
    ("l_shoulder", "neck"),
    ("l_elbow", "l_shoulder"),
    ("l_hand", "l_shoulder"),
    ("r_shoulder", "neck"),
    ("r_elbow", "r_shoulder"),
    ("r_hand", "r_shoulder"),
    ("l_hip", "root"),
    ("l_knee", "l_hip"),
    ("l_foot", "l_knee"),
    ("r_hip", "root"),
    ("r_knee", "r_hip"),
    ("r_foot", "r_knee"),
)

# (joint, far reference, λ in leg lengths). Hands: far from the same-side
# shoulder = arm stretched (a bent running arm is not). Elbows: away from the
# same-side hip = arm lifted or pushed out. Feet: far from the other foot =
# a long stride or a kick. Knees: away from each other = legs spread.
# Trunk joints: far from the root = leaning or crouching out of the upright.
_DEFAULT_FAR_REF: tuple[tuple[str, str, float], ...] = (
    ("spine", "root", 0.42),
    ("neck", "root", 0.70),
    ("head", "root", 0.85),
    ("l_shoulder", "l_hip", 0.72),
    ("l_elbow", "l_hip", 0.45),
    ("l_hand", "l_shoulder", 0.50),
    ("r_shoulder", "r_hip", 0.72),
    ("r_elbow", "r_hip", 0.45),
    ("r_hand", "r_shoulder", 0.50),
    ("l_hip", "r_hip", 0.25),
    ("l_knee", "r_knee", 0.35),
    ("l_foot", "r_foot", 0.45),
    ("r_hip", "l_hip", 0.25),
    ("r_knee", "l_knee", 0.35),
    ("r_foot", "l_foot", 0.45),
)


@dataclass(frozen=True)
class PartitionScheme:
    """The space partition rules (paper §3.2, Table 1) and the noise threshold.

    Attributes:
        high_ref: ``(joint, reference)`` pairs: joint is *high* when it is above
            the reference along the up axis. Every model joint but the root.
        far_ref: ``(joint, reference, λ)``: joint is *far* when its distance to
            the reference exceeds λ leg lengths (body units).
        lean_margin: body units; the trunk joints (``lean_joints``) are front
            or left of the root only beyond this margin.
        lean_joints: the joints the lean margin applies to.
        noise_seconds: ε, seconds. A run of equal codes shorter than this is
            space noise (paper's SpaceNoise) and is absorbed into the keyspace
            before it. The paper's ε is a fraction of the clip length, which a
            live stream does not have; a duration is the causal equivalent.
        root_window: seconds over which the root's speed is measured
            (a finite difference, which also smooths the capture noise).
        root_turn_window: seconds over which the heading change is measured;
            about one stride, so that the swing of the hips cancels.
        root_turn_smooth: seconds of frames up to each end of that window
            whose hip directions are averaged into the heading there: camera-based
            capture jitters, and with single frames 2 or 4 cm of jitter on every
            joint made most straight walks of other performers turning ones
            (``benchmarks/eval_retrieval.py``, other performers; docs/results.md). Half a
            stride: shorter spans held less jitter, longer ones notice a turn
            later. 0 takes single frames (libraries written before this setting
            existed were built so).
        root_heading: the body lines whose horizontal directions make the
            heading: ``"hips+shoulders"`` (the sum of both unit directions;
            default) or ``"hips"`` alone (libraries written before this
            setting existed were built so). With 4 cm of jitter on every joint
            the hips alone read straight walks of other performers as turning
            ones (``benchmarks/eval_retrieval.py``, other performers; docs/results.md).
            The front and left bits of the other joints keep the hips' frame.
        root_forward_speed: body units per second; root front bit threshold.
        root_turn_rate: radians per second of heading change; root left bit
            (turning left) and high bit (turning right) threshold.
        root_rise_speed: body units per second upwards; rising faster sets the
            root far bit (a walk's bob stays below it, a jump does not).
        root_fast_speed: body units per second horizontally; root far bit
            threshold (between a brisk walk and a run: 2.2 leg lengths/s ≈ 2 m/s).

    The defaults were chosen on the Bandai Namco development clips by looking
    at walk, run and raise/wave clips; they are in body units and seconds so
    that they carry over to other performers, skeletons and capture rates.
    """

    high_ref: tuple[tuple[str, str], ...] = field(default=_DEFAULT_HIGH_REF)
    far_ref: tuple[tuple[str, str, float], ...] = field(default=_DEFAULT_FAR_REF)
    lean_margin: float = 0.06
    lean_joints: tuple[str, ...] = ("spine", "neck", "head")
    noise_seconds: float = 0.1
    root_window: float = 0.2
    root_turn_window: float = 1.0
    root_turn_smooth: float = 0.5
    root_heading: str = "hips+shoulders"
    root_forward_speed: float = 0.25
    root_turn_rate: float = 0.25
    root_rise_speed: float = 0.5
    root_fast_speed: float = 2.2

    def __post_init__(self) -> None:
        others = set(MODEL_JOINTS[1:])
        for label, table in (("high_ref", self.high_ref), ("far_ref", self.far_ref)):
            joints = [row[0] for row in table]
            if sorted(joints) != sorted(others):
                missing = sorted(others - set(joints))
                extra = sorted(set(joints) - others)
                raise ValueError(
                    f"{label} must name each model joint but the root exactly once "
                    f"(missing {missing}, unexpected or repeated {extra or [j for j in joints if joints.count(j) > 1]})"
                )
            for row in table:
                if row[1] not in MODEL_INDEX or row[1] == row[0]:
                    raise ValueError(
                        f"{label}: {row[0]} needs another model joint as reference, got {row[1]!r}"
                    )
        for joint, _, lam in self.far_ref:
            if not (math.isfinite(lam) and lam > 0):
                raise ValueError(f"far_ref: λ of {joint} must be > 0 body units, got {lam}")
        if self.root_heading not in HEADINGS:
            raise ValueError(f"root_heading must be one of {HEADINGS}, got {self.root_heading!r}")
        bad = [j for j in self.lean_joints if j not in MODEL_INDEX or j == "root"]
        if bad:
            raise ValueError(f"lean_joints must be model joints other than the root, got {bad}")
        for name in (
            "lean_margin",
            "noise_seconds",
            "root_window",
            "root_turn_window",
            "root_turn_smooth",
            "root_forward_speed",
            "root_turn_rate",
            "root_rise_speed",
            "root_fast_speed",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0) or (
                name.endswith("window") and value <= 0
            ):
                raise ValueError(f"{name} must be a finite number >= 0 (windows > 0), got {value}")

    # -- arrays for the kernel ---------------------------------------------------------

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(high_ref, far_ref, far_lambda, margin)`` indexed by model joint (root row unused).

        Computed once per scheme (a live session starts in microseconds); the
        kernels only read them.
        """
        return _scheme_arrays(self)

    def _arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        margin = np.zeros(N_MODEL, dtype=np.float64)
        for joint in self.lean_joints:
            margin[MODEL_INDEX[joint]] = self.lean_margin
        high = np.zeros(N_MODEL, dtype=np.int64)
        far = np.zeros(N_MODEL, dtype=np.int64)
        lam = np.ones(N_MODEL, dtype=np.float64)
        for joint, ref in self.high_ref:
            high[MODEL_INDEX[joint]] = MODEL_INDEX[ref]
        for joint, ref, value in self.far_ref:
            far[MODEL_INDEX[joint]] = MODEL_INDEX[ref]
            lam[MODEL_INDEX[joint]] = value
        return high, far, lam, margin

    def root_window_frames(self, fps: float) -> tuple[int, int]:
        """Frames back for the root's speed and for its heading at ``fps`` (each at least one)."""
        return (
            max(1, round(self.root_window * fps)),
            max(1, round(self.root_turn_window * fps)),
        )

    def root_turn_span(self, fps: float) -> int:
        """Frames averaged at each end of the heading window at ``fps`` (at least one)."""
        return max(1, round(self.root_turn_smooth * fps))

    def noise_frames(self, fps: float) -> int:
        """Runs shorter than this many frames are space noise at ``fps`` (at least 1)."""
        return max(1, math.ceil(self.noise_seconds * fps - 1e-9))

    # -- JSON --------------------------------------------------------------------------

    def to_dict(self) -> dict:
        return {
            "high_ref": {j: r for j, r in self.high_ref},
            "far_ref": {j: [r, lam] for j, r, lam in self.far_ref},
            "lean_margin": self.lean_margin,
            "lean_joints": list(self.lean_joints),
            "noise_seconds": self.noise_seconds,
            "root_window": self.root_window,
            "root_turn_window": self.root_turn_window,
            "root_turn_smooth": self.root_turn_smooth,
            "root_heading": self.root_heading,
            "root_forward_speed": self.root_forward_speed,
            "root_turn_rate": self.root_turn_rate,
            "root_rise_speed": self.root_rise_speed,
            "root_fast_speed": self.root_fast_speed,
        }

    @classmethod
    def from_dict(cls, data: dict) -> PartitionScheme:
        kwargs = dict(data)
        kwargs.setdefault("root_turn_smooth", 0.0)  # written before it existed: single frames
        kwargs.setdefault("root_heading", "hips")  # likewise: the hips alone
        kwargs["high_ref"] = tuple((j, r) for j, r in data["high_ref"].items())
        kwargs["far_ref"] = tuple((j, r, float(lam)) for j, (r, lam) in data["far_ref"].items())
        if "lean_joints" in data:
            kwargs["lean_joints"] = tuple(data["lean_joints"])
        return cls(**kwargs)


@dataclass(frozen=True)
class BodyParams:
    """What the rules need to know of the capture: up axis and scale.

    ``up`` is a unit vector in capture coordinates; ``scale`` is the leg
    length in capture units (one body unit); ``fps`` frames per second.
    """

    up: tuple[float, float, float]
    scale: float
    fps: float

    def __post_init__(self) -> None:
        if len(self.up) != 3 or not math.isclose(math.hypot(*self.up), 1.0, rel_tol=1e-6):
            raise ValueError(f"up must be a unit 3-vector, got {self.up}")
        if not (math.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"scale must be a leg length > 0 in capture units, got {self.scale}")
        if not (math.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"fps must be > 0 frames per second, got {self.fps}")


@functools.lru_cache(maxsize=64)
def _scheme_arrays(
    scheme: PartitionScheme,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    return scheme._arrays()


@kernel
def _line(pos, t, a, b, up):  # pragma: no cover
    """The horizontal part of joint a − joint b at frame t, and its length."""
    hx, hy, hz = _flat(
        pos[t, a, 0] - pos[t, b, 0], pos[t, a, 1] - pos[t, b, 1], pos[t, a, 2] - pos[t, b, 2], up
    )
    return hx, hy, hz, math.sqrt(hx * hx + hy * hy + hz * hz)


@kernel
def _body_left(pos, t, up):  # pragma: no cover
    """Unit 'left' of the body at frame t: horizontal (l_hip − r_hip), else shoulders."""
    for a, b in ((10, 13), (4, 7)):
        hx, hy, hz, n = _line(pos, t, a, b, up)
        if n > 1e-12:
            return hx / n, hy / n, hz / n
    # degenerate (hips and shoulders vertical): any horizontal direction
    ax, ay, az = (1.0, 0.0, 0.0) if abs(up[0]) < 0.9 else (0.0, 1.0, 0.0)
    hx, hy, hz = _flat(ax, ay, az, up)
    n = math.sqrt(hx * hx + hy * hy + hz * hz)
    return hx / n, hy / n, hz / n


@kernel
def _heading_left(pos, t, up, shoulders):  # pragma: no cover
    """The left that the heading follows at frame t: the body's left (:func:`_body_left`), plus
    the shoulders' unit horizontal direction if ``shoulders`` (not normalised: only the
    direction of its window means counts)."""
    lx, ly, lz = _body_left(pos, t, up)
    if shoulders:
        hx, hy, hz, n = _line(pos, t, 4, 7, up)
        if n > 1e-12:
            lx += hx / n
            ly += hy / n
            lz += hz / n
    return lx, ly, lz


@kernel
def _left_sums(pos, up, shoulders, out):  # pragma: no cover
    """``out[i]`` = the sum of the heading's left (:func:`_heading_left`) over frames 0..i
    (the headings' means)."""
    sx = sy = sz = 0.0
    for t in range(pos.shape[0]):
        lx, ly, lz = _heading_left(pos, t, up, shoulders)
        sx += lx
        sy += ly
        sz += lz
        out[t, 0] = sx
        out[t, 1] = sy
        out[t, 2] = sz


@kernel
def _codes_kernel(
    pos,
    lefts,
    first,
    window,
    turn_window,
    turn_span,
    up,
    scale,
    fps,
    high_ref,
    far_ref,
    far_lam,
    margin,
    thresholds,
    out,
):  # pragma: no cover
    """Codes of frames ``first..n-1`` of ``pos`` (n, 16, 3) into ``out[t - first]``.

    ``thresholds`` = (forward speed, turn rate, rise speed, fast speed).
    The root's speed at frame t is measured against frame max(0, t - window),
    its heading against frame max(0, t - turn_window), each heading the mean over
    the ``turn_span`` frames up to it (fewer near frame 0, as many at both ends).
    ``lefts[i]`` is the running sum of the heading's left (:func:`_heading_left`) over
    frames 0..i (:func:`_left_sums`; the live ring keeps the session's own).
    """
    n = pos.shape[0]
    for t in range(first, n):
        lx, ly, lz = _body_left(pos, t, up)
        # forward = left × up
        fx = ly * up[2] - lz * up[1]
        fy = lz * up[0] - lx * up[2]
        fz = lx * up[1] - ly * up[0]
        rx, ry, rz = pos[t, 0, 0], pos[t, 0, 1], pos[t, 0, 2]
        row = out[t - first]
        for j in range(1, 16):
            dx = pos[t, j, 0] - rx
            dy = pos[t, j, 1] - ry
            dz = pos[t, j, 2] - rz
            code = 0
            m = margin[j] * scale
            if dx * fx + dy * fy + dz * fz > m:
                code += 8
            if dx * lx + dy * ly + dz * lz > m:
                code += 4
            h = high_ref[j]
            if (pos[t, j, 0] - pos[t, h, 0]) * up[0] + (pos[t, j, 1] - pos[t, h, 1]) * up[1] + (
                pos[t, j, 2] - pos[t, h, 2]
            ) * up[2] > 0.0:
                code += 2
            g = far_ref[j]
            ex = pos[t, j, 0] - pos[t, g, 0]
            ey = pos[t, j, 1] - pos[t, g, 1]
            ez = pos[t, j, 2] - pos[t, g, 2]
            lim = far_lam[j] * scale
            if ex * ex + ey * ey + ez * ez > lim * lim:
                code += 1
            row[j] = code
        code = 0
        s = max(t - window, 0)
        if s < t:
            dt = (t - s) / fps
            vx = (rx - pos[s, 0, 0]) / (dt * scale)
            vy = (ry - pos[s, 0, 1]) / (dt * scale)
            vz = (rz - pos[s, 0, 2]) / (dt * scale)
            vu = vx * up[0] + vy * up[1] + vz * up[2]
            hx, hy, hz = vx - vu * up[0], vy - vu * up[1], vz - vu * up[2]
            if vx * fx + vy * fy + vz * fz > thresholds[0]:
                code += 8
            if vu > thresholds[2] or math.sqrt(hx * hx + hy * hy + hz * hz) > thresholds[3]:
                code += 1
        s = max(t - turn_window, 0)
        if s < t:
            # heading change about up, from the past heading to the current one, each the
            # mean direction over the `turn_span` frames up to its end of the window
            # (capture jitter in the body lines would otherwise read as turning), both means
            # over as many frames, one window apart, in the same phase of the stride. The
            # running sums of the directions give each mean in two reads, at any rate.
            count = min(turn_span, s + 1)
            ax, ay, az = lefts[s, 0], lefts[s, 1], lefts[s, 2]
            bx, by, bz = lefts[t, 0], lefts[t, 1], lefts[t, 2]
            if s >= count:  # else the sums start at the first frame
                ax -= lefts[s - count, 0]
                ay -= lefts[s - count, 1]
                az -= lefts[s - count, 2]
            bx -= lefts[t - count, 0]
            by -= lefts[t - count, 1]
            bz -= lefts[t - count, 2]
            cx = ay * bz - az * by
            cy = az * bx - ax * bz
            cz = ax * by - ay * bx
            turn = math.atan2(cx * up[0] + cy * up[1] + cz * up[2], ax * bx + ay * by + az * bz)
            rate = turn * fps / (t - s)
            if rate > thresholds[1]:
                code += 4
            elif rate < -thresholds[1]:
                code += 2
        row[0] = code


class CodeComputer:
    """Space codes for frames of model positions with one scheme and capture.

    Holds the scheme's arrays so that the per-frame online path does no
    Python-side setup.
    """

    def __init__(self, scheme: PartitionScheme, body: BodyParams) -> None:
        self.scheme = scheme
        self.body = body
        self.high_ref, self.far_ref, self.far_lam, self.margin = scheme.arrays()
        self.up = np.asarray(body.up, dtype=np.float64)
        self.window, self.turn_window = scheme.root_window_frames(body.fps)
        self.turn_span = scheme.root_turn_span(body.fps)
        self.shoulders = HEADINGS.index(scheme.root_heading)
        #: frames of history a frame's codes depend on (the heading's running sums reach
        #: one frame before the window's first mean)
        self.history = max(self.window, self.turn_window + self.turn_span)
        self.thresholds = np.array(
            [
                scheme.root_forward_speed,
                scheme.root_turn_rate,
                scheme.root_rise_speed,
                scheme.root_fast_speed,
            ],
            dtype=np.float64,
        )
        self._args = (
            self.window,
            self.turn_window,
            self.turn_span,
            self.up,
            float(body.scale),
            float(body.fps),
            self.high_ref,
            self.far_ref,
            self.far_lam,
            self.margin,
            self.thresholds,
        )
        self._one = np.zeros((1, N_MODEL), dtype=np.uint8)

    def codes(self, positions: np.ndarray, first: int = 0) -> np.ndarray:
        """Codes ``(n - first, 16)`` uint8 of frames ``first..n-1`` of ``positions`` (n, 16, 3).

        Frames before ``first`` serve only as the root's history.
        """
        out = np.zeros((positions.shape[0] - first, N_MODEL), dtype=np.uint8)
        if out.shape[0] > 0:
            lefts = np.empty((positions.shape[0], 3))
            _left_sums(positions, self.up, self.shoulders, lefts)
            _codes_kernel(positions, lefts, first, *self._args, out)
        return out


def _check_positions(positions: np.ndarray) -> np.ndarray:
    pos = np.ascontiguousarray(positions, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[1:] != (N_MODEL, 3):
        raise ValueError(f"model positions must have shape (n_frames, 16, 3), got {pos.shape}")
    if not np.isfinite(pos).all():
        frame = int(np.flatnonzero(~np.isfinite(pos).all(axis=(1, 2)))[0])
        raise ValueError(f"model positions must be finite; frame {frame} is not")
    return pos


def space_codes(
    positions: np.ndarray, body: BodyParams, scheme: PartitionScheme | None = None
) -> np.ndarray:
    """Space codes ``(n_frames, 16)`` uint8 of model positions ``(n_frames, 16, 3)`` (paper §3.2)."""
    pos = _check_positions(positions)
    return CodeComputer(scheme or PartitionScheme(), body).codes(pos)


def code_bits(code: int) -> dict[str, int]:
    """The four rule bits of a space code."""
    return {
        "front": (code >> 3) & 1,
        "left": (code >> 2) & 1,
        "high": (code >> 1) & 1,
        "far": code & 1,
    }


def code_letters(code: int) -> str:
    """A space code as four letters: F(ront) L(eft) H(igh) X (far), '.' where the bit is 0."""
    return "".join(ch if code & bit else "." for ch, bit in zip("FLHX", (8, 4, 2, 1), strict=True))
