"""The wire format, version 1: the one module that encodes and decodes it.

Everything that goes over a socket is built and read here: the service's
transports, the listener and the replayer all call these functions, so a
sender and the receiver cannot disagree. The docs' wire format page (docs/wire-format.md)
documents the same layout for independent clients.

The addresses and topics below have the default prefixes ``mocap/v1`` (in) and
``recog/v1`` (out); every encoder and decoder takes another (:func:`check_prefix`),
the OSC address of a prefix being ``/<prefix>/`` (:func:`osc_head`).

In (performer names: letters, digits, ``-``, ``_``, ``.``; no ``/``):

* OSC ``/mocap/v1/<performer>/frame`` type tags ``,di`` + 48 ``f``: capture
  time (s, float64), frame index (int32), then x, y, z of the 16 model joints
  in :data:`mocaprec.engine.skeleton.MODEL_JOINTS` order, metres, Y up. Bundles (also
  nested) of such messages are read element by element. DESIGN's form is read
  too: ``,i`` + 48 numbers (no time) in a bundle whose time tag is the capture
  time (:func:`split_timed`; the service takes a frame's arrival time where the
  tag says "immediately" or there is no bundle). In every form the numbers may
  be ``f`` or ``d`` and the index ``i`` or ``h`` (within int32, as the outputs
  carry it); a capture time of :data:`FLOAT32_TIME` s or more as ``f`` (a Unix
  time, as python-osc sends a Python float) is refused, reason ``time``.
* OSC ``/mocap/v1/<performer>/joint/<joint> ,difff`` (or ``,ifff``, timed as
  above): the per-joint form, for senders that send a message per joint:
  capture time, frame index, x, y, z of
  one model joint (its :data:`mocaprec.engine.skeleton.MODEL_JOINTS` name). A frame is
  whole once all 16 joints of one frame index have come, in any order, in one
  bundle or in several datagrams (:class:`mocaprec.stream.joint_frames.JointFrames`).
* OSC ``/mocap/v1/<performer>/keypoints/<layout> ,di`` + 3K ``f`` (or ``,i`` +
  3K, timed as above): a camera pose estimator's K keypoints of one frame in a
  layout of :data:`mocaprec.engine.keypoints.LAYOUTS` (``coco17``, ``body25``,
  ``mediapipe33``, ``h36m17``), NaN (or exactly 0, 0, 0, as OpenPose writes it) where
  lost; read as the frame of model joints
  :func:`mocaprec.engine.keypoints.model_positions` makes of them.
* OSC ``/mocap/v1/<performer>/hierarchy ,s`` (BVH HIERARCHY text) and
  ``/mocap/v1/<performer>/channels ,di`` + n ``f`` (one BVH MOTION row).
* OSC VMC ``/VMC/Ext/Bone/Pos ,sfffffff`` (bone, local position, local
  rotation quaternion x y z w), ``/VMC/Ext/Root/Pos`` likewise, ``/VMC/Ext/T ,f``.
* MQTT ``mocap/v1/<performer>/frame``: JSON ``{"t", "frame", "joints": [[x, y, z] × 16]}``
  or the binary payload below; ``mocap/v1/<performer>/hierarchy`` (text,
  retained); ``mocap/v1/<performer>/channels``: JSON ``{"t", "frame", "channels": [...]}``
  or binary; ``mocap/v1/<performer>/keypoints/<layout>``: JSON ``{"t", "frame",
  "points": [[x, y, z] × K]}`` (``null`` where lost) or binary of kind 3.
* Binary payload (little-endian): ``b"MOCP"``, uint8 version (1), uint8 kind
  (1 positions, 2 channels, 3 keypoints), uint16 count of values, float64 t, int32 frame,
  then ``count`` float32 (48 for positions). 20 bytes of header.

Out:

* OSC ``/recog/v1/<performer>/label ,sf`` (rule label, confidence 0..1),
  ``/recog/v1/<performer>/knn ,sf``, ``/recog/v1/<performer>/match ,isfs``
  (rank from 0, clip id, distance, clip label),
  ``/recog/v1/<performer>/stats ,iiiifd`` (candidates, joint distances, DTW
  cells, window frames, query seconds, window end t),
  ``/recog/v1/<performer>/state ,s`` (``active`` or ``lost``), and when the
  service reports them ``/recog/v1/<performer>/keyspace ,sidi`` (joint, space
  code 0..15, capture time and frame index where the keyspace starts).
* MQTT ``recog/v1/<performer>/label`` JSON ``{"label", "confidence", "t"}``
  (QoS 1, retained), ``recog/v1/<performer>/match`` JSON ``{"t", "window",
  "knn", "matches": [{"clip", "label", "distance", "source", "start"}], "stats"}``, ``recog/v1/<performer>/state`` (retained) and
  ``recog/v1/$state`` ``online``/``offline`` (retained, the last will);
  ``recog/v1/<performer>/keyspace`` JSON ``{"joint", "code", "t", "frame"}``.
"""

from __future__ import annotations

import functools
import json
import math
import re
import struct
from dataclasses import dataclass, field, replace

import numpy as np
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message import OscMessage
from pythonosc.osc_message_builder import OscMessageBuilder

from mocaprec.engine.errors import TransportError
from mocaprec.engine.keypoints import LAYOUTS, model_positions
from mocaprec.engine.skeleton import MODEL_INDEX, MODEL_JOINTS, N_MODEL

VERSION = 1
N_FLOATS = 3 * N_MODEL
PERFORMER = re.compile(r"[A-Za-z0-9_.\-]{1,64}")

#: the default prefixes of frames in and events out: MQTT topics ``mocap/v1/<performer>/frame``,
#: OSC addresses ``/mocap/v1/<performer>/frame`` (:func:`osc_head`); both configurable
MQTT_IN = "mocap/v1"
MQTT_OUT = "recog/v1"
VMC_BONE = "/VMC/Ext/Bone/Pos"
VMC_ROOT = "/VMC/Ext/Root/Pos"
VMC_TIME = "/VMC/Ext/T"

BINARY_MAGIC = b"MOCP"
KIND_POSITIONS = 1
KIND_CHANNELS = 2
KIND_KEYPOINTS = 3
_BIN_HEAD = struct.Struct("<4sBBHdi")
_BUNDLE = b"#bundle\0"


#: seconds from which a capture time sent as a 32-bit float is refused: its steps are then 2 s
#: and more (a Unix time's are 128 s), where a capture time counted from the start keeps
#: steps of a millisecond or two for hours
FLOAT32_TIME = 2.0**24


class WireError(TransportError):
    """A packet that is not wire format v1; ``reason`` is a short key used in the counters."""

    def __init__(self, reason: str, message: str) -> None:
        self.reason = reason
        super().__init__(message)


# --- decoded packets -------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Frame:
    """Positions of the 16 model joints ``(16, 3)`` float64 at capture time ``t`` (s).

    ``checked`` says the decoder validated it (name, values, shape); the
    recognizer validates any other frame (the Python API's) itself. ``lost``:
    some joint has a NaN coordinate, a joint the sender lost (occluded, out of
    view); the session holds that joint's last position for a while
    (:attr:`mocaprec.engine.session.SessionSettings.hold`).
    """

    performer: str
    t: float
    index: int
    joints: np.ndarray
    checked: bool = field(default=False, repr=False)
    lost: bool = field(default=False, repr=False)


@dataclass(frozen=True, eq=False)
class Channels:
    """One row of BVH channel values at capture time ``t`` (s); ``checked`` as for :class:`Frame`."""

    performer: str
    t: float
    index: int
    values: np.ndarray
    checked: bool = field(default=False, repr=False)


@dataclass(frozen=True)
class JointPosition:
    """One model joint of one frame (the per-joint form): ``joint`` indexes
    :data:`mocaprec.engine.skeleton.MODEL_JOINTS`; ``position`` x, y, z in metres, Y up."""

    performer: str
    t: float
    index: int
    joint: int
    position: tuple[float, float, float]


@dataclass(frozen=True)
class Hierarchy:
    """A performer's BVH HIERARCHY text, announced before its channel rows."""

    performer: str
    text: str


@dataclass(frozen=True)
class VmcBone:
    """One VMC bone (or the root, ``bone == ""``): local position and rotation (x, y, z, w)."""

    bone: str
    position: tuple[float, float, float]
    rotation: tuple[float, float, float, float]


@dataclass(frozen=True)
class VmcTime:
    """VMC's ``/VMC/Ext/T``: the sender's time in seconds."""

    t: float


#: what a recognizer is fed (:meth:`mocaprec.stream.recognizer.Recognizer.feed`)
Packet = Frame | Channels | Hierarchy
#: what :func:`decode_osc_message` gives
OscPacket = Frame | JointPosition | Channels | Hierarchy | VmcBone | VmcTime


# --- OSC primitives --------------------------------------------------------------------------


def _osc_string(text: str) -> bytes:
    raw = text.encode("utf-8") + b"\0"
    return raw + b"\0" * (-len(raw) % 4)


def osc_message(address: str, tags: str, *args) -> bytes:
    """Encode one OSC message; ``tags`` without the comma (``"sf"``), one per argument."""
    if len(tags) != len(args):
        raise ValueError(f"{len(tags)} type tags for {len(args)} arguments")
    out = [_osc_string(address), _osc_string("," + tags)]
    for tag, arg in zip(tags, args, strict=True):
        if tag == "s":
            out.append(_osc_string(str(arg)))
        elif tag == "i":
            out.append(struct.pack(">i", int(arg)))
        elif tag == "f":
            out.append(struct.pack(">f", float(arg)))
        elif tag == "d":
            out.append(struct.pack(">d", float(arg)))
        else:
            raise ValueError(f"unsupported OSC type tag {tag!r}")
    return b"".join(out)


def osc_bundle(messages: list[bytes], timetag: int = 1) -> bytes:
    """An OSC bundle of encoded messages (timetag 1 = "immediately")."""
    parts = [_BUNDLE, struct.pack(">Q", timetag)]
    for m in messages:
        parts.append(struct.pack(">i", len(m)))
        parts.append(m)
    return b"".join(parts)


def _read_string(data: bytes, pos: int) -> tuple[str, int]:
    end = data.find(b"\0", pos)
    if end < 0:
        raise WireError("truncated", "an OSC string has no terminating NUL")
    text = data[pos:end].decode("utf-8", errors="replace")
    return text, end + 1 + (-(end + 1 - pos) % 4)


_ARG = {"i": struct.Struct(">i"), "f": struct.Struct(">f"), "d": struct.Struct(">d")}
_ARG["h"] = struct.Struct(">q")
_ARG["t"] = struct.Struct(">Q")


def parse_message(data: bytes) -> tuple[str, str, list]:
    """Decode one OSC message: ``(address, tags without comma, arguments)``."""
    if not data.startswith(b"/"):
        raise WireError("address", "an OSC message must start with '/'")
    address, pos = _read_string(data, 0)
    if pos >= len(data) or data[pos : pos + 1] != b",":
        raise WireError("type_tags", f"{address}: no type tag string")
    tags, pos = _read_string(data, pos)
    tags = tags[1:]
    args: list = []
    for tag in tags:
        if tag == "s":
            if pos >= len(data):
                raise WireError("truncated", f"{address}: message ends before its arguments")
            text, pos = _read_string(data, pos)
            args.append(text)
        elif tag in _ARG:
            s = _ARG[tag]
            if pos + s.size > len(data):
                raise WireError("truncated", f"{address}: message ends before its arguments")
            args.append(s.unpack_from(data, pos)[0])
            pos += s.size
        elif tag == "b":
            if pos + 4 > len(data):
                raise WireError("truncated", f"{address}: message ends before its arguments")
            (n,) = struct.unpack_from(">i", data, pos)
            if n < 0 or pos + 4 + n > len(data):
                raise WireError("truncated", f"{address}: a blob of {n} bytes does not fit")
            args.append(bytes(data[pos + 4 : pos + 4 + n]))
            pos += 4 + n + (-n % 4)
        elif tag in "TF":
            args.append(tag == "T")
        elif tag in "NI":
            args.append(None)
        else:
            raise WireError("type_tags", f"{address}: unsupported OSC type tag {tag!r}")
    return address, tags, args


#: seconds from the NTP epoch (1900), which OSC time tags count from, to the Unix epoch
NTP_UNIX = 2208988800
_IMMEDIATE = 1


def timetag_seconds(tag: int) -> float | None:
    """An OSC time tag (64-bit NTP fixed point) as Unix seconds; None for "immediately" (and 0)."""
    if tag <= _IMMEDIATE:
        return None
    return float((tag >> 32) - NTP_UNIX) + (tag & 0xFFFFFFFF) / 2.0**32


#: bytes of the largest MQTT payload read (a frame is under 4 kB, a 100-joint hierarchy's text
#: about 10 kB): what an OSC datagram can hold, so that both transports take the same
MAX_PAYLOAD = 65536
#: bundles nested deeper than this are refused, reason ``depth`` (senders nest one or two)
MAX_BUNDLE_DEPTH = 8


def split_timed(
    data: bytes, timetag: float | None = None
) -> tuple[list[tuple[bytes, float | None]], list[str]]:
    """The messages of a datagram, each with the time tag of the innermost bundle holding it
    that has one (Unix seconds, :func:`timetag_seconds`; None if none has), and errors:
    ``truncated``, or ``depth`` for a bundle nested past :data:`MAX_BUNDLE_DEPTH` (skipped,
    its siblings still read).

    One pass with a stack of the open bundles, not recursion: a datagram of bundles nested
    a thousand deep costs what its bytes do, and each message is copied once.
    """
    if not data.startswith(_BUNDLE):
        return [(data, timetag)], []
    messages: list[tuple[bytes, float | None]] = []
    errors: list[str] = []
    stack: list[tuple[int, float | None]] = []  # (end, time tag) of each open bundle
    pos, end, tag = 0, len(data), timetag  # the bundle to open: data[pos:end]
    opening = True
    while True:
        if opening:
            opening = False
            if end - pos < 16 or len(stack) >= MAX_BUNDLE_DEPTH:
                errors.append("truncated" if end - pos < 16 else "depth")
                pos = end  # skipped: its parent goes on after it
            else:
                own = timetag_seconds(struct.unpack_from(">Q", data, pos + 8)[0])
                stack.append((end, tag if own is None else own))
                pos += 16
        if not stack:
            return messages, errors
        end, tag = stack[-1]
        if pos >= end:
            stack.pop()
            continue
        if pos + 4 > end:
            errors.append("truncated")
            pos = end
            continue
        (n,) = struct.unpack_from(">i", data, pos)
        pos += 4
        if n <= 0 or pos + n > end:
            errors.append("truncated")
            pos = end
            continue
        if data.startswith(_BUNDLE, pos):
            end, opening = pos + n, True  # into the nested bundle, with this one's time tag
            continue
        messages.append((data[pos : pos + n], tag))
        pos += n


def split_packet(data: bytes) -> tuple[list[bytes], list[str]]:
    """The messages of a datagram (itself, or a bundle's elements, nested) and errors of truncation."""
    messages, errors = split_timed(data)
    return [m for m, _ in messages], errors


# --- frames in -------------------------------------------------------------------------------

_FRAME_TAGS = _osc_string(",di" + "f" * N_FLOATS)
_FRAME_ARGS = struct.Struct(f">di{N_FLOATS}f")


def check_performer(name: str) -> str:
    """The performer name if it is valid on the wire, else ``WireError``."""
    if not PERFORMER.fullmatch(name):
        raise WireError(
            "performer", f"performer {name!r} must be 1-64 of letters, digits, '-', '_', '.'"
        )
    return name


def _check_index(performer: str, index) -> int:
    """A frame index as the outputs carry it (int32: the keyspace messages' ``i``)."""
    if isinstance(index, bool) or not isinstance(index, int | np.integer):
        raise WireError(
            "arguments", f"{performer}: the frame index {index!r} is not a whole number"
        )
    if not -(2**31) <= index < 2**31:
        raise WireError(
            "arguments", f"{performer}: the frame index {index} does not fit in 32 bits"
        )
    return int(index)


def _check_frame(performer: str, t: float, values: np.ndarray, lost_ok: bool = False) -> bool:
    """Whether some value is NaN, a joint the sender lost (allowed in positions, ``lost_ok``);
    ``WireError`` for a capture time that is not finite, an infinite value, or any NaN
    where it is not allowed (channel values)."""
    if not math.isfinite(t):
        raise WireError("nan", f"{performer}: capture time is {t}")
    if np.isfinite(values).all():
        return False
    if lost_ok and not np.isinf(values).any():
        return True
    what = "infinite" if lost_ok else "NaN or infinite"
    raise WireError("nan", f"{performer}: a {'joint coordinate' if lost_ok else 'value'} is {what}")


def validated(packet: Frame | Channels) -> Frame | Channels:
    """A frame or channel row made outside the decoders, checked like a decoded one.

    ``WireError`` names the performer and what is wrong (name, shape, NaN).
    """
    if not isinstance(packet.performer, str):
        raise WireError("performer", f"performer {packet.performer!r} is not a name (a str)")
    check_performer(packet.performer)
    try:
        t = float(packet.t)
    except (TypeError, ValueError):
        raise WireError(
            "arguments", f"{packet.performer}: the capture time {packet.t!r} is not a number"
        ) from None
    if isinstance(packet, Frame):
        try:
            values = np.ascontiguousarray(packet.joints, dtype=np.float64)
        except (TypeError, ValueError):
            raise WireError("arguments", f"{packet.performer}: joints are not numbers") from None
        if values.shape != (N_MODEL, 3):
            raise WireError(
                "arguments", f"{packet.performer}: joints must be (16, 3), got {values.shape}"
            )
    else:
        try:
            values = np.ascontiguousarray(packet.values, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise WireError("arguments", f"{packet.performer}: channels are not numbers") from None
    lost = _check_frame(packet.performer, t, values, isinstance(packet, Frame))
    index = _check_index(packet.performer, packet.index)
    if isinstance(packet, Frame):
        return replace(packet, t=t, index=index, joints=values, checked=True, lost=lost)
    return replace(packet, t=t, index=index, values=values, checked=True)


def osc_head(prefix: str) -> str:
    """The OSC address start of a prefix: ``mocap/v1`` → ``/mocap/v1/`` (the OSC addresses
    take the same prefixes as the MQTT topics, :func:`check_prefix`)."""
    return f"/{prefix}/"


@functools.cache
def _heads(prefix: str) -> tuple[str, bytes]:
    head = osc_head(prefix)
    return head, head.encode()


_DEFAULT_IN = _heads(MQTT_IN)  # the common case, without the cache's call


def encode_frame(
    performer: str, t: float, index: int, joints: np.ndarray, prefix: str = MQTT_IN
) -> bytes:
    """OSC ``/mocap/v1/<performer>/frame ,di`` + 48 f."""
    return (
        _osc_string(f"{osc_head(prefix)}{performer}/frame")
        + _FRAME_TAGS
        + _FRAME_ARGS.pack(float(t), int(index), *_frame_values(joints))
    )


def _frame_values(joints: np.ndarray) -> list[float]:
    flat = np.asarray(joints, dtype=np.float64).reshape(-1)
    if flat.size != N_FLOATS:
        raise ValueError(f"a frame has {N_MODEL} joints × 3, got {flat.size} values")
    return flat.tolist()


def timetag_of(unix_seconds: float) -> int:
    """Unix seconds as an OSC time tag (64-bit NTP fixed point; :func:`timetag_seconds` back)."""
    whole = math.floor(unix_seconds)
    fraction = min(int((unix_seconds - whole) * 2**32), 2**32 - 1)
    return (int(whole) + NTP_UNIX) << 32 | fraction


_TIMED_TAGS = _osc_string(",i" + "f" * N_FLOATS)
_TIMED_ARGS = struct.Struct(f">i{N_FLOATS}f")
_FRAME_SIZE = len(_FRAME_TAGS) + _FRAME_ARGS.size  # a frame message after its address
_TIMED_SIZE = len(_TIMED_TAGS) + _TIMED_ARGS.size


def encode_timed_frame(
    performer: str, unix_seconds: float, index: int, joints: np.ndarray, prefix: str = MQTT_IN
) -> bytes:
    """The bundle-timed frame: a bundle whose time tag is the capture time (Unix seconds)
    holding ``/mocap/v1/<performer>/frame ,i`` + 48 f (no time argument)."""
    message = (
        _osc_string(f"{osc_head(prefix)}{performer}/frame")
        + _TIMED_TAGS
        + _TIMED_ARGS.pack(int(index), *_frame_values(joints))
    )
    return osc_bundle([message], timetag_of(unix_seconds))


def encode_hierarchy(performer: str, text: str, prefix: str = MQTT_IN) -> bytes:
    """OSC ``/mocap/v1/<performer>/hierarchy ,s``."""
    return osc_message(f"{osc_head(prefix)}{performer}/hierarchy", "s", text)


def encode_channels(
    performer: str, t: float, index: int, values: np.ndarray, prefix: str = MQTT_IN
) -> bytes:
    """OSC ``/mocap/v1/<performer>/channels ,di`` + n f."""
    vals = np.asarray(values, dtype=np.float64).reshape(-1)
    n = vals.size
    return (
        _osc_string(f"{osc_head(prefix)}{performer}/channels")
        + _osc_string(",di" + "f" * n)
        + struct.pack(f">di{n}f", float(t), int(index), *vals.tolist())
    )


def encode_joint(
    performer: str, joint: str, t: float, index: int, xyz, prefix: str = MQTT_IN
) -> bytes:
    """OSC ``/mocap/v1/<performer>/joint/<joint> ,difff``."""
    x, y, z = (float(v) for v in xyz)
    return osc_message(
        f"{osc_head(prefix)}{performer}/joint/{joint}", "difff", float(t), int(index), x, y, z
    )


def encode_keypoints(
    performer: str, t: float, index: int, points: np.ndarray, layout: str, prefix: str = MQTT_IN
) -> bytes:
    """OSC ``/mocap/v1/<performer>/keypoints/<layout> ,di`` + 3K ``f``: a pose estimator's K
    keypoints of one frame (:data:`mocaprec.engine.keypoints.LAYOUTS` order), NaN where lost."""
    vals = np.asarray(points, dtype=np.float64).reshape(-1).tolist()
    address = f"{osc_head(prefix)}{performer}/keypoints/{layout}"
    form = _KEYPOINT_FORMS.get(layout)
    if form and len(vals) == 3 * len(LAYOUTS[layout]):  # one pack, as the frame message
        return _osc_string(address) + form[0] + form[1].pack(float(t), int(index), *vals)
    # another layout or count, as a test of the decoder sends: the message as asked
    return osc_message(address, "di" + "f" * len(vals), float(t), int(index), *vals)


def encode_joints(
    performer: str, t: float, index: int, joints: np.ndarray, prefix: str = MQTT_IN
) -> bytes:
    """A frame in the per-joint form: one bundle of 16 ``/joint/<joint>`` messages."""
    rows = np.asarray(joints, dtype=np.float64).reshape(N_MODEL, 3)
    return osc_bundle(
        [encode_joint(performer, j, t, index, rows[k], prefix) for k, j in enumerate(MODEL_JOINTS)]
    )


def _timed(address: str, tags: str, args: list, timetag: float | None, form: str):
    """``(t, index, numbers)`` of a message ``,di`` + numbers (ours: the capture time first), or
    ``,i`` + numbers (the capture time in the bundle's time tag, ``timetag``); numbers may be
    ``f`` or ``d``, the index ``i`` or ``h``."""
    if tags[:1] in ("i", "h"):
        if timetag is None:
            raise WireError(
                "timetag",
                f"{address}: no capture time: send it as the first argument ({form}) or "
                "in the time tag of the bundle holding the message",
            )
        t, index, numbers, rest = timetag, args[0], args[1:], tags[1:]
    elif tags[:1] in ("d", "f") and tags[1:2] in ("i", "h"):
        t, index, numbers, rest = args[0], args[1], args[2:], tags[2:]
    else:
        raise WireError("arguments", f"{address}: expected type tags {form}, got ,{tags[:12]}")
    if rest.strip("fd"):
        raise WireError("arguments", f"{address}: expected type tags {form}, got ,{tags[:12]}")
    if tags[:1] == "f" and abs(t) >= FLOAT32_TIME:
        # python-osc sends a Python float as 'f': time.time() arrives in steps of 128 s
        raise WireError(
            "time",
            f"{address}: capture time {t:.0f} s as a 32-bit float ('f'), which holds a Unix "
            "time to a few minutes only: send it as a 64-bit float ('d'; python-osc: "
            "OscMessageBuilder.add_arg(t, 'd')), or as seconds since the capture started",
        )
    return t, _check_index(address, index), numbers


def _joint_position(
    address: str, head: str, tags: str, args: list, timetag: float | None
) -> JointPosition:
    performer, _, joint = address[len(head) :].partition("/joint/")
    performer = check_performer(performer)
    if joint not in MODEL_INDEX:
        raise WireError(
            "joint", f"{address}: unknown joint {joint!r} (one of {', '.join(MODEL_JOINTS)})"
        )
    t, index, xyz = _timed(address, tags, args, timetag, ",difff")
    if len(xyz) != 3:
        raise WireError("arguments", f"{address}: expected type tags ,difff, got ,{tags}")
    # NaN: the sender lost the joint (held by the session, as in the frame forms)
    if not math.isfinite(t) or any(math.isinf(v) for v in xyz):
        raise WireError("nan", f"{address}: a NaN capture time or an infinite value")
    return JointPosition(performer, t, index, MODEL_INDEX[joint], tuple(xyz))


def _keypoint_form(names: tuple[str, ...]) -> tuple[bytes, struct.Struct, int]:
    """Our keypoints message of a layout after its address: the type tags, the arguments'
    struct, and the two's length."""
    tags = _osc_string(",di" + "f" * (3 * len(names)))
    args = struct.Struct(f">di{3 * len(names)}f")
    return tags, args, len(tags) + args.size


#: per layout, the fixed form of our keypoints message (made once: the layout names come
#: off the network, and a cache of them would grow with every bad one)
_KEYPOINT_FORMS = {layout: _keypoint_form(names) for layout, names in LAYOUTS.items()}


def _keypoint_frame(where: str, performer: str, layout: str, t: float, index: int, values) -> Frame:
    """The model-joint frame of one frame of keypoints (:func:`mocaprec.engine.keypoints.model_positions`);
    ``WireError`` for an unknown layout, a wrong count, a capture time that is not finite or
    an infinite value. A NaN keypoint, or one at exactly (0, 0, 0), is lost, and so are the
    model joints made from it."""
    names = LAYOUTS.get(layout)
    if names is None:
        raise WireError(
            "layout", f"{where}: unknown keypoint layout {layout!r} (one of {', '.join(LAYOUTS)})"
        )
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    if values.size != 3 * len(names):
        raise WireError(
            "arguments",
            f"{where}: {layout} has {len(names)} keypoints, {3 * len(names)} numbers; "
            f"got {values.size}",
        )
    _check_frame(performer, t, values, True)
    joints = model_positions(values.reshape(len(names), 3), layout)
    return Frame(performer, t, index, joints, True, bool(np.isnan(joints).any()))


def _performer_kind(address: str, head: str) -> tuple[str, str]:
    rest = address[len(head) :]
    performer, _, kind = rest.rpartition("/")
    return check_performer(performer), kind


def decode_osc_message(
    data: bytes, prefix: str = MQTT_IN, timetag: float | None = None
) -> OscPacket | None:
    """One OSC message → a :class:`Frame`, :class:`JointPosition`, :class:`Channels`,
    :class:`Hierarchy`, :class:`VmcBone` or :class:`VmcTime`; ``WireError`` names what is
    wrong. ``prefix``: the addresses' prefix, ``/<prefix>/<performer>/frame``. ``timetag``
    (Unix seconds): the capture time of a frame, joint or channel row that does not carry
    one (``,i`` + numbers: the time tag of its bundle, as DESIGN puts it). None for a VMC
    message that carries nothing the service uses."""
    head, raw = _DEFAULT_IN if prefix == MQTT_IN else _heads(prefix)
    if data.startswith(raw):
        frame = _fast_frame(data, head, raw, timetag)
        if frame is not None:
            return frame
    address, tags, args = parse_message(data)
    if address.startswith(head):
        return _ours(address, head, tags, args, timetag)
    return _vmc(address, head, tags, args)


def _fast_frame(data: bytes, head: str, raw: bytes, timetag: float | None) -> Frame | None:
    """A fixed-layout frame message, ours or the bundle-timed one, or our keypoints message,
    decoded with one unpack (the frame path); None where the general path must decide."""
    end = data.find(b"\0", len(raw))
    if end > 0:
        pos = end + 1 + (-(end + 1) % 4)
        vals = None
        if data.startswith(_FRAME_TAGS, pos) and len(data) == pos + _FRAME_SIZE:
            vals = _FRAME_ARGS.unpack_from(data, pos + len(_FRAME_TAGS))
            t, index, first = vals[0], vals[1], 2
        elif (
            timetag is not None
            and data.startswith(_TIMED_TAGS, pos)
            and len(data) == pos + _TIMED_SIZE
        ):
            vals = _TIMED_ARGS.unpack_from(data, pos + len(_TIMED_TAGS))
            t, index, first = timetag, vals[0], 1
        elif data.find(b"/keypoints/", len(raw), end) > 0:
            address = data[:end].decode("utf-8", errors="replace")
            performer, _, layout = address[len(head) :].partition("/keypoints/")
            form = _KEYPOINT_FORMS.get(layout)
            if form and data.startswith(form[0], pos) and len(data) == pos + form[2]:
                t, index, *numbers = form[1].unpack_from(data, pos + len(form[0]))
                return _keypoint_frame(address, check_performer(performer), layout, t,
                                       index, numbers)  # fmt: skip
        if vals is not None:
            address = data[:end].decode("utf-8", errors="replace")
            if address.endswith("/frame"):
                performer = check_performer(address[len(head) : -len("/frame")])
                # a NaN or ±inf anywhere makes the sum non-finite (float32s cannot overflow it)
                lost = False
                if not math.isfinite(sum(vals)):
                    lost = _check_frame(performer, t, np.array(vals[first:]), True)
                joints = np.array(vals[first:], dtype=np.float64).reshape(N_MODEL, 3)
                return Frame(performer, t, index, joints, True, lost)
    return None


def _ours(address: str, head: str, tags: str, args: list, timetag: float | None) -> OscPacket:
    """A message under our prefix, by its kind: a joint, keypoints, a frame, channels or a
    hierarchy (the general path: any argument layout, each checked)."""
    if "/joint/" in address:
        return _joint_position(address, head, tags, args, timetag)
    if "/keypoints/" in address:
        performer, _, layout = address[len(head) :].partition("/keypoints/")
        performer = check_performer(performer)
        t, index, numbers = _timed(address, tags, args, timetag, ",di + 3K f")
        return _keypoint_frame(address, performer, layout, float(t), index, numbers)
    performer, kind = _performer_kind(address, head)
    if kind == "frame":
        expected = f",di + {N_FLOATS} f"
        t, index, numbers = _timed(address, tags, args, timetag, expected)
        if len(numbers) != N_FLOATS:
            raise WireError(
                "arguments",
                f"{address}: expected type tags {expected}, got ,{tags[:12]}… "
                f"({len(tags)} arguments)",
            )
        joints = np.array(numbers, dtype=np.float64).reshape(N_MODEL, 3)
        lost = _check_frame(performer, t, joints, True)
        return Frame(performer, t, index, joints, True, lost)
    if kind == "channels":
        t, index, numbers = _timed(address, tags, args, timetag, ",di + floats")
        if not numbers:
            raise WireError("arguments", f"{address}: expected type tags ,di + floats")
        values = np.array(numbers, dtype=np.float64)
        _check_frame(performer, t, values)
        return Channels(performer, t, index, values, True)
    if kind == "hierarchy":
        if tags != "s":
            raise WireError("arguments", f"{address}: expected type tags ,s")
        return Hierarchy(performer, args[0])
    raise WireError(
        "address",
        f"{address}: unknown message (frame, joint/<joint>, keypoints/<layout>, channels "
        "or hierarchy)",
    )


def _vmc(address: str, head: str, tags: str, args: list) -> OscPacket | None:
    """A VMC message (bones, root, time), None for one that carries nothing we use; any
    other address is not the wire's."""
    if address in (VMC_BONE, VMC_ROOT):
        if len(tags) < 8 or tags[0] != "s" or set(tags[1:8]) != {"f"}:
            raise WireError("arguments", f"{address}: expected type tags ,sfffffff")
        bone = np.array(args[1:8], dtype=np.float64)
        if not np.isfinite(bone).all():
            raise WireError("nan", f"{address}: a NaN or infinite value")
        name = "" if address == VMC_ROOT else args[0]
        return VmcBone(name, tuple(bone[:3].tolist()), tuple(bone[3:7].tolist()))
    if address == VMC_TIME:
        if tags != "f" or not math.isfinite(args[0]):
            raise WireError("arguments", f"{address}: expected one finite float")
        return VmcTime(float(args[0]))
    if address.startswith("/VMC/"):
        return None  # other VMC messages (blend shapes, devices) carry nothing we use
    raise WireError("address", f"{address}: not a wire v1 address (ours are under {head})")


# --- MQTT payloads ---------------------------------------------------------------------------


TOPIC_PREFIX = re.compile(r"[^/+#\s]+(/[^/+#\s]+)*")


def check_prefix(prefix: str) -> str:
    """A prefix of MQTT topics and OSC addresses: levels without wildcards or spaces, no
    leading or trailing ``/`` (several recognizer workers can each own one, e.g.
    ``site-a/mocap/v1``; over OSC it is ``/site-a/mocap/v1/<performer>/frame``)."""
    if not TOPIC_PREFIX.fullmatch(prefix):
        raise ValueError(
            f"a topic or address prefix is levels like mocap/v1 (no leading or trailing /, "
            f"no + or #, no spaces), got {prefix!r}"
        )
    return prefix


def mqtt_topic(kind: str, performer: str, prefix: str = MQTT_IN) -> str:
    """``<prefix>/<performer>/<kind>``: a performer's topic in (frame, hierarchy, channels,
    keypoints) or out (label, match, state, keyspace); ``+`` as the performer subscribes to all."""
    return f"{prefix}/{performer}/{kind}"


def service_topic(name: str, prefix: str = MQTT_OUT) -> str:
    """The service's own retained topics: ``<prefix>/$state`` (online, offline) and
    ``<prefix>/$stats`` (its counters)."""
    return f"{prefix}/${name}"


def encode_binary(t: float, index: int, values: np.ndarray, kind: int = KIND_POSITIONS) -> bytes:
    """The compact binary payload (header + little-endian float32)."""
    vals = np.asarray(values, dtype="<f4").reshape(-1)
    return (
        _BIN_HEAD.pack(BINARY_MAGIC, VERSION, kind, vals.size, float(t), int(index))
        + vals.tobytes()
    )


def encode_json_frame(t: float, index: int, joints: np.ndarray) -> bytes:
    """The JSON frame payload ``{"t", "frame", "joints"}`` (float64 kept exactly)."""
    rows = np.asarray(joints, dtype=np.float64).reshape(N_MODEL, 3).tolist()
    return json.dumps({"t": float(t), "frame": int(index), "joints": rows}).encode()


def encode_json_keypoints(t: float, index: int, points: np.ndarray) -> bytes:
    """The JSON keypoints payload ``{"t", "frame", "points": [[x, y, z], ...]}`` (NaN as null)."""
    rows = [
        [None if math.isnan(v) else v for v in row]
        for row in np.asarray(points, dtype=np.float64).reshape(-1, 3).tolist()
    ]
    return json.dumps({"t": float(t), "frame": int(index), "points": rows}).encode()


def encode_json_channels(t: float, index: int, values: np.ndarray) -> bytes:
    vals = np.asarray(values, dtype=np.float64).reshape(-1).tolist()
    return json.dumps({"t": float(t), "frame": int(index), "channels": vals}).encode()


def _decode_binary(performer: str, payload: bytes, want: int):
    if len(payload) < _BIN_HEAD.size:
        raise WireError("truncated", f"{performer}: binary payload shorter than its header")
    magic, version, kind, count, t, index = _BIN_HEAD.unpack_from(payload)
    if magic != BINARY_MAGIC or version != VERSION:
        raise WireError("payload", f"{performer}: not a v1 binary payload")
    if kind != want:
        raise WireError("payload", f"{performer}: binary payload of kind {kind}, expected {want}")
    if len(payload) != _BIN_HEAD.size + 4 * count:
        raise WireError("truncated", f"{performer}: binary payload length does not match its count")
    with np.errstate(invalid="ignore"):  # a signalling NaN warns when widened; it is a NaN below
        values = np.frombuffer(payload, dtype="<f4", offset=_BIN_HEAD.size).astype(np.float64)
    return t, index, values


def _decode_json(performer: str, payload: bytes, key: str):
    try:
        doc = json.loads(payload)
        t = float(doc["t"])
        index = int(doc["frame"])
        if index != doc["frame"]:
            raise ValueError(f"frame must be a whole number, got {doc['frame']!r}")
        index = _check_index(performer, index)
        values = np.asarray(doc[key], dtype=np.float64)
    except (ValueError, KeyError, TypeError, OverflowError) as exc:
        raise WireError(
            "payload", f"{performer}: JSON payload needs t, frame, {key}: {exc}"
        ) from None
    return t, index, values


def decode_mqtt(topic: str, payload: bytes, prefix: str = MQTT_IN):
    """One MQTT message on ``<prefix>/<performer>/<kind>`` → Frame, Channels or Hierarchy."""
    if len(payload) > MAX_PAYLOAD:  # refused before anything reads it
        raise WireError(
            "size", f"{topic}: a payload of {len(payload)} bytes, the most is {MAX_PAYLOAD}"
        )
    if not topic.startswith(prefix + "/"):
        raise WireError("address", f"{topic}: not under {prefix}/")
    rest = topic[len(prefix) + 1 :]
    payload = bytes(payload)
    if "/keypoints/" in rest:
        performer, _, layout = rest.partition("/keypoints/")
        check_performer(performer)
        if payload.startswith(b"{"):
            t, index, values = _decode_json(performer, payload, "points")
        else:
            t, index, values = _decode_binary(performer, payload, KIND_KEYPOINTS)
        return _keypoint_frame(topic, performer, layout, t, index, values)
    performer, _, kind = rest.rpartition("/")
    check_performer(performer)
    if kind == "hierarchy":
        return Hierarchy(performer, payload.decode("utf-8", errors="replace"))
    if kind not in ("frame", "channels"):
        raise WireError(
            "address",
            f"{topic}: unknown kind {kind!r} (frame, keypoints/<layout>, channels or hierarchy)",
        )
    want = KIND_POSITIONS if kind == "frame" else KIND_CHANNELS
    if payload.startswith(b"{"):
        t, index, values = _decode_json(
            performer, payload, "joints" if kind == "frame" else "channels"
        )
    else:
        t, index, values = _decode_binary(performer, payload, want)
    # a lost joint is NaN in either payload (null in JSON); channel values are all there
    lost = _check_frame(performer, t, values, kind == "frame")
    if kind == "channels":
        return Channels(performer, t, index, values.reshape(-1), True)
    if values.size != N_FLOATS:
        raise WireError("arguments", f"{topic}: a frame has {N_FLOATS} values, got {values.size}")
    joints = np.ascontiguousarray(values.reshape(N_MODEL, 3))
    return Frame(performer, t, index, joints, True, lost)


# --- out -------------------------------------------------------------------------------------


def _out_message(address: str, tags: str, *args) -> OscMessage:
    # the recognizer's output is a few messages a second a performer: python-osc builds it
    builder = OscMessageBuilder(address)
    for tag, arg in zip(tags, args, strict=True):
        builder.add_arg(arg, tag)
    return builder.build()


def osc_label(performer: str, label: str, confidence: float, prefix: str = MQTT_OUT) -> bytes:
    address = f"{osc_head(prefix)}{performer}/label"
    return _out_message(address, "sf", label, float(confidence)).dgram


def osc_state(performer: str, state: str, prefix: str = MQTT_OUT) -> bytes:
    return _out_message(f"{osc_head(prefix)}{performer}/state", "s", state).dgram


def osc_keyspace(
    performer: str, joint: str, code: int, start: float, frame: int, prefix: str = MQTT_OUT
) -> bytes:
    address = f"{osc_head(prefix)}{performer}/keyspace"
    return _out_message(address, "sidi", joint, int(code), float(start), int(frame)).dgram


def osc_match(performer: str, doc: dict, prefix: str = MQTT_OUT) -> bytes:
    """One window query document as a bundle (sent "immediately"): its knn message, a match
    message per clip in rank order, and a stats message."""
    p = f"{osc_head(prefix)}{performer}"
    bundle = OscBundleBuilder(IMMEDIATELY)
    knn = doc["knn"]
    bundle.add_content(_out_message(f"{p}/knn", "sf", knn["label"], float(knn["confidence"])))
    for rank, m in enumerate(doc["matches"]):
        match = _out_message(
            f"{p}/match", "isfs", rank, m["clip"], float(m["distance"]), m["label"]
        )
        bundle.add_content(match)
    s = doc["stats"]
    stats = _out_message(
        f"{p}/stats",
        "iiiifd",
        int(s.get("candidates", 0)),
        int(s.get("joint_distances", 0)),
        int(s.get("dtw_cells", 0)),
        int(doc["window"]["frames"]),
        float(s.get("seconds", 0.0)),
        float(doc["t"]),
    )
    bundle.add_content(stats)
    return bundle.build().dgram


#: a pose message's type tags: capture time, frame, the 16 joints' x, y, z
POSE_TAGS = "di" + "f" * 48
#: a health message's: fps, frames in, taken, dropped, queued, refused, the worker's state
HEALTH_TAGS = "fiiiiis"


def osc_pose(performer: str, t: float, frame: int, joints, prefix: str = MQTT_OUT) -> bytes:
    """A performer's pose for a live view (:class:`mocaprec.engine.session.PoseChange`: the
    16 joints in the figure's frame, in leg lengths), 48 floats: the frame path's
    own encoder, not python-osc's builder (up to 60 a second a performer)."""
    address = f"{osc_head(prefix)}{performer}/pose"
    return osc_message(address, POSE_TAGS, float(t), int(frame), *np.asarray(joints).ravel())


def osc_health(performer: str, health, prefix: str = MQTT_OUT) -> bytes:
    """A performer's :class:`mocaprec.stream.recognizer.HealthEvent` (once a second)."""
    h = health
    return _out_message(f"{osc_head(prefix)}{performer}/health", HEALTH_TAGS, float(h.fps),
                        h.frames_in, h.frames, h.dropped, h.queued, h.refused,
                        h.worker).dgram  # fmt: skip


def json_pose(t: float, frame: int, joints) -> bytes:
    """A pose as MQTT sends it: joints to the millimetre of a 1-m leg."""
    points = np.round(np.asarray(joints, dtype=np.float64), 3).tolist()
    return json.dumps({"t": t, "frame": int(frame), "joints": points}).encode()


def json_health(health) -> bytes:
    h = health
    return json.dumps({"fps": h.fps, "frames_in": h.frames_in, "frames": h.frames,
                       "dropped": h.dropped, "queued": h.queued, "refused": h.refused,
                       "worker": h.worker}).encode()  # fmt: skip


def decode_output(data: bytes, prefix: str = MQTT_OUT) -> list[tuple[str, str, list]]:
    """The ``(performer, kind, args)`` of the recognizer messages in a datagram (for listeners).

    Read with the project's own parser, as input is: python-osc's logs every malformed
    datagram on the root logger (a flood of them, a flood of lines) and skips type tags it
    does not know, where a listener should count a bad datagram and say why once."""
    messages, _ = split_packet(data)
    head = osc_head(prefix)
    out = []
    for m in messages:
        address, _, args = parse_message(m)
        if not address.startswith(head):
            raise WireError("address", f"{address}: not a {head.rstrip('/')} address")
        performer, _, kind = address[len(head) :].rpartition("/")
        out.append((performer, kind, args))
    return out


def json_keyspace(joint: str, code: int, start: float, frame: int) -> bytes:
    return json.dumps({"joint": joint, "code": int(code), "t": start, "frame": int(frame)}).encode()


def json_match(doc: dict) -> bytes:
    """A window query's match document (:func:`mocaprec.engine.session.window_document`) as sent."""
    return json.dumps(doc).encode()


def json_label(label: str, confidence: float, t: float) -> bytes:
    return json.dumps({"label": label, "confidence": round(float(confidence), 6), "t": t}).encode()
