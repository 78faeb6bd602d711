"""BVH reading: hierarchy, channels and motion, from ``.bvh`` or ``.bvh.gz``.

The grammar is the usual one (Biovision, as written by MotionBuilder, Blender,
Bandai Namco, CMU's converters)::

    HIERARCHY
    ROOT <name> { OFFSET x y z  CHANNELS n <ch>...  (JOINT <name> {...} | End Site { OFFSET x y z })* }
    MOTION
    Frames: <n>
    Frame Time: <seconds>
    <n rows of channel values>

Any number of channels per joint (each of X/Y/Z position and X/Y/Z rotation at
most once, in any order) and several ROOTs are accepted; names may contain
spaces ("Bip01 L Thigh"). Every problem is a :class:`~mocaprec.engine.errors.BvhError`
naming the file, the line and what was expected there. More rows than ``<n>``
are all read, with a warning (Rokoko's exports write one more); CRLF and lone-CR
line ends read as newlines. Joint names are UTF-8, or else Shift-JIS (Japanese tools).
"""

from __future__ import annotations

import io
import logging
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mocaprec.engine.errors import BvhError
from mocaprec.engine.hierarchy import CHANNEL_KINDS, Hierarchy
from mocaprec.engine.kinematics import forward_kinematics

log = logging.getLogger("mocaprec.bvh")


@dataclass(frozen=True, eq=False)
class Motion:
    """A BVH clip: hierarchy, channel values and world positions.

    ``channels`` is ``(n_frames, n_channels)`` float64 as in the file (degrees
    for rotations, file units for positions); ``positions`` is
    ``(n_frames, n_joints, 3)`` float64 world positions of the joints named in
    ``names`` (file order, end sites excluded), in the file's units; ``fps``
    is frames per second (1 / Frame Time, snapped to a whole number when the
    file's Frame Time is a rounded 1/N).
    """

    source: str
    hierarchy: Hierarchy
    channels: np.ndarray
    frame_time: float
    positions: np.ndarray

    @property
    def names(self) -> list[str]:
        return self.hierarchy.joint_names

    @property
    def n_frames(self) -> int:
        return int(self.channels.shape[0])

    @property
    def fps(self) -> float:
        return fps_from_frame_time(self.frame_time)

    @property
    def duration(self) -> float:
        """Seconds from the first to one frame past the last frame."""
        return self.n_frames / self.fps

    def end_site_positions(self) -> np.ndarray:
        """World positions of every node, end sites included, ``(n_frames, n_nodes, 3)``."""
        return forward_kinematics(self.hierarchy, self.channels, end_sites=True)


def fps_from_frame_time(frame_time: float) -> float:
    """Frames per second for a Frame Time; 0.0333333 gives 30.0, not 30.00003."""
    fps = 1.0 / frame_time
    nearest = round(fps)
    if nearest > 0 and abs(fps - nearest) <= 1e-4 * nearest:
        return float(nearest)
    return fps


def _decode(raw: bytes) -> str:
    """A hierarchy line as text: UTF-8, else Shift-JIS (cp932: Japanese tools' joint names,
    as MikuMikuDance's 左ひじ), else UTF-8 with replacement characters."""
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        pass
    try:
        return raw.decode("cp932")
    except UnicodeDecodeError:
        return raw.decode("utf-8", errors="replace")


#: joints nested deeper than this are refused (skeletons nest 10 to 30, fingers included)
MAX_DEPTH = 256
#: bytes of the longest hierarchy line read (``End Site { OFFSET 0 0 0 }`` is 30)
MAX_HIERARCHY_LINE = 65536
#: bytes a motion row may take per value (17 digits, sign, exponent and spaces: about 25)
MAX_VALUE_BYTES = 64
#: the shortest Frame Time read, in seconds (1000 fps: what a live session takes,
#: :data:`mocaprec.engine.session.MAX_FPS`), and the longest (a frame every 10 s)
FRAME_TIMES = (1e-3, 10.0)


class _Tokens:
    """Whitespace-separated tokens of the hierarchy part, each with its 1-based line number.

    Braces are tokens of their own wherever they stand (``End Site { OFFSET 0 0 0 }``).
    """

    def __init__(self, lines: list[bytes], source: str) -> None:
        self.lines = lines
        self.source = source
        self.items: list[tuple[str, int]] = []
        self.pos = 0
        self.motion_line: int | None = None  # index of the line after MOTION
        for number, raw in enumerate(lines, start=1):
            if len(raw) > MAX_HIERARCHY_LINE:
                raise BvhError(
                    source, number, f"a line of {len(raw)} bytes in the hierarchy, the most "
                    f"read is {MAX_HIERARCHY_LINE}",
                )  # fmt: skip
            words = _decode(raw).replace("{", " { ").replace("}", " } ").split()
            if words and words[0].upper() == "MOTION":
                self.motion_line = number
                break
            self.items.extend((w, number) for w in words)

    @property
    def line(self) -> int:
        """Line of the next token (or of the end)."""
        if self.pos < len(self.items):
            return self.items[self.pos][1]
        return self.motion_line if self.motion_line is not None else max(len(self.lines), 1)

    def peek(self) -> str | None:
        return self.items[self.pos][0] if self.pos < len(self.items) else None

    def take(self) -> tuple[str, int]:
        if self.pos >= len(self.items):
            raise self.error(self._end_message())
        item = self.items[self.pos]
        self.pos += 1
        return item

    def rest_of_line(self, line: int) -> list[str]:
        """Tokens left on ``line``, up to a brace."""
        out = []
        while self.pos < len(self.items) and self.items[self.pos][1] == line:
            if self.items[self.pos][0] in "{}":
                break
            out.append(self.items[self.pos][0])
            self.pos += 1
        return out

    def _end_message(self) -> str:
        return "found MOTION" if self.motion_line is not None else "found end of file"

    def error(self, message: str, line: int | None = None) -> BvhError:
        return BvhError(self.source, self.line if line is None else line, message)


def _float(text: str, tokens: _Tokens, line: int, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise tokens.error(f"expected a number for {what}, found {text!r}", line) from None
    if not np.isfinite(value):
        raise tokens.error(f"expected a finite number for {what}, found {text!r}", line)
    return value


class _Builder:
    def __init__(self) -> None:
        self.names: list[str] = []
        self.parents: list[int] = []
        self.offsets: list[tuple[float, ...]] = []
        self.channels: list[tuple[str, ...]] = []
        self.end_site: list[bool] = []


def _parse_node(
    tk: _Tokens, b: _Builder, name: str, parent: int, is_end: bool, opened_at: int, depth: int = 1
) -> None:
    """Parse ``{ ... }`` of one node whose keyword and name have been read; ``depth`` is how
    deep it is (the root 1), past :data:`MAX_DEPTH` an error rather than a RecursionError."""
    if depth > MAX_DEPTH:
        raise tk.error(f"joints nested more than {MAX_DEPTH} deep", opened_at)
    if tk.peek() != "{":
        found = tk.peek()
        raise tk.error(
            f"expected '{{' to open {name!r}, "
            + (f"found {found!r}" if found else tk._end_message())
        )
    tk.take()
    index = len(b.names)
    b.names.append(name)
    b.parents.append(parent)
    b.offsets.append((0.0, 0.0, 0.0))
    b.channels.append(())
    b.end_site.append(is_end)
    seen_offset = False
    while True:
        if tk.peek() is None:
            raise tk.error(
                f"expected '}}' to close {name!r} (opened at line {opened_at}), {tk._end_message()}"
            )
        key, line = tk.take()
        upper = key.upper()
        if key == "}":
            break
        if upper == "OFFSET":
            values = tk.rest_of_line(line)
            if len(values) != 3:
                raise tk.error(f"expected 'OFFSET x y z' in {name!r}", line)
            b.offsets[index] = tuple(_float(v, tk, line, f"the OFFSET of {name!r}") for v in values)
            seen_offset = True
        elif upper == "CHANNELS":
            if is_end:
                raise tk.error(f"expected no CHANNELS in the End Site of {name!r}", line)
            b.channels[index] = _parse_channels(tk.rest_of_line(line), tk, line, name)
        elif upper == "JOINT":
            if is_end:
                raise tk.error(f"expected OFFSET or '}}' in the End Site of {name!r}", line)
            child = " ".join(tk.rest_of_line(line))
            if not child:
                raise tk.error("expected a joint name after JOINT", line)
            _parse_node(tk, b, child, index, False, line, depth + 1)
        elif upper == "END" and (tk.peek() or "").upper() == "SITE":
            tk.take()
            if is_end:
                raise tk.error(f"expected OFFSET or '}}' in the End Site of {name!r}", line)
            _parse_node(tk, b, f"{name}_end", index, True, line, depth + 1)
        else:
            raise tk.error(
                f"expected OFFSET, CHANNELS, JOINT, End Site or '}}' in {name!r}, found {key!r}",
                line,
            )
    if not seen_offset:
        raise tk.error(f"expected an OFFSET in {name!r} (opened at line {opened_at})", opened_at)


def _parse_channels(words: list[str], tk: _Tokens, line: int, name: str) -> tuple[str, ...]:
    try:
        count = int(words[0])
    except (IndexError, ValueError):
        raise tk.error(f"expected 'CHANNELS <count> <names...>' in {name!r}", line) from None
    names = tuple(words[1:])
    if count < 0 or len(names) != count:
        raise tk.error(f"expected {count} channel names in {name!r}, found {len(names)}", line)
    seen = set()
    for ch in names:
        kind = CHANNEL_KINDS.get(ch.lower())
        if kind is None:
            raise tk.error(
                f"expected a channel name (Xposition, Yposition, Zposition, Xrotation, "
                f"Yrotation, Zrotation) in {name!r}, found {ch!r}",
                line,
            )
        if kind in seen:
            raise tk.error(
                f"expected each channel at most once in {name!r}, found {ch!r} twice", line
            )
        seen.add(kind)
    return names


def _as_bytes(data: bytes | str) -> bytes:
    """The text as bytes, without the byte order mark some Windows tools write first, and
    with newlines for the lone carriage returns of classic Mac OS line ends."""
    if isinstance(data, str):
        data = data.encode("utf-8")
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    if b"\n" not in data and b"\r" in data:  # a file with newlines: a scan to its first
        data = data.replace(b"\r", b"\n")
    return data


def parse_hierarchy(data: bytes | str, source: str = "<hierarchy>") -> tuple[Hierarchy, int | None]:
    """Parse the HIERARCHY part; return it and the index of the line after MOTION.

    The index is ``None`` when the text ends without MOTION.

    Accepts a hierarchy on its own (as announced on the wire) as well as a whole file.
    """
    data = _as_bytes(data)
    lines = data.split(b"\n")
    if not data.strip():
        raise BvhError(source, 1, "expected 'HIERARCHY', found an empty file")
    tk = _Tokens(lines, source)
    first = tk.peek()
    if first is None or first.upper() != "HIERARCHY":
        found = " ".join(w for w, ln in tk.items[:6] if ln == tk.line) if first else "MOTION"
        raise tk.error(f"expected 'HIERARCHY', found {found[:40]!r}")
    tk.take()
    b = _Builder()
    while tk.peek() is not None:
        key, line = tk.take()
        if key.upper() == "ROOT":
            name = " ".join(tk.rest_of_line(line))
            if not name:
                raise tk.error("expected a joint name after ROOT", line)
            _parse_node(tk, b, name, -1, False, line)
        elif key == "}":
            raise tk.error("expected ROOT or MOTION, found an unmatched '}'", line)
        else:
            raise tk.error(f"expected ROOT or MOTION, found {key!r}", line)
    if not b.names:
        raise tk.error("expected a ROOT joint in the hierarchy")
    motion_line = tk.motion_line
    channel_counts = [len(c) for c in b.channels]
    start = np.concatenate([[0], np.cumsum(channel_counts)[:-1]]).astype(np.int64)
    arrays = [
        np.asarray(b.parents, dtype=np.int64),
        np.asarray(b.offsets, dtype=np.float64).reshape(-1, 3),
        start,
        np.asarray(b.end_site, dtype=bool),
    ]
    for a in arrays:
        a.flags.writeable = False  # shared between the clips of a session (see the cache)
    text_end = len(lines) if motion_line is None else motion_line - 1
    hierarchy = Hierarchy(
        names=tuple(b.names),
        parents=arrays[0],
        offsets=arrays[1],
        channels=tuple(b.channels),
        channel_start=arrays[2],
        is_end_site=arrays[3],
        text="\n".join(_decode(line) for line in lines[:text_end]),
    )
    return hierarchy, motion_line


_HIERARCHY_CACHE: dict[bytes, tuple[Hierarchy, int | None]] = {}
_HIERARCHY_CACHE_SIZE = 64


def _cached_hierarchy(data: bytes, source: str) -> tuple[Hierarchy, int | None]:
    """``parse_hierarchy``, remembering recent results by their exact text.

    The clips of one capture session share a hierarchy byte for byte; parsing
    it once per session instead of once per file halves the load time of a
    folder of short clips. Only successful parses are kept.
    """
    end = data.find(b"MOTION")
    if end < 0:
        return parse_hierarchy(data, source)
    key = data[: end + 6]
    hit = _HIERARCHY_CACHE.get(key)
    if hit is None:
        hit = parse_hierarchy(data, source)
        if len(_HIERARCHY_CACHE) >= _HIERARCHY_CACHE_SIZE:
            _HIERARCHY_CACHE.pop(next(iter(_HIERARCHY_CACHE)))
        _HIERARCHY_CACHE[key] = hit
    return hit


def _header_value(lines: list[bytes], index: int, source: str, label: str) -> tuple[str, int]:
    """Find the next non-empty line at or after ``index``; check it starts with ``label``."""
    while index < len(lines) and not lines[index].strip():
        index += 1
    if index >= len(lines):
        raise BvhError(source, index, f"expected '{label} <value>' after MOTION, found end of file")
    text = lines[index].decode("utf-8", errors="replace").strip()
    words = " ".join(text.split())  # "Frame\tTime:" and "Frame  Time:" too
    if not words.lower().startswith(label.lower()):
        raise BvhError(source, index + 1, f"expected '{label} <value>', found {text[:40]!r}")
    return words[len(label) :].strip(), index + 1


def parse_bvh(data: bytes | str, source: str = "<bvh>") -> Motion:
    """Parse a whole BVH text into a :class:`Motion` (world positions included)."""
    data = _as_bytes(data)
    hierarchy, motion_line = _cached_hierarchy(data, source)
    lines = data.split(b"\n")
    if motion_line is None:
        raise BvhError(source, len(lines), "expected MOTION after the hierarchy, found end of file")
    value, nxt = _header_value(lines, motion_line, source, "Frames:")
    try:
        n_frames = int(value)
    except ValueError:
        raise BvhError(source, nxt, f"expected a whole number of frames, found {value!r}") from None
    if n_frames < 0:
        raise BvhError(source, nxt, f"expected a frame count >= 0, found {n_frames}")
    value, nxt = _header_value(lines, nxt, source, "Frame Time:")
    try:
        frame_time = float(value)
    except ValueError:
        raise BvhError(source, nxt, f"expected a frame time in seconds, found {value!r}") from None
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise BvhError(source, nxt, f"expected a frame time > 0 seconds, found {value!r}")
    shortest, longest = FRAME_TIMES
    if not shortest * (1 - 1e-6) <= frame_time <= longest:  # a rounded 1/1000 is 1000 fps
        raise BvhError(
            source,
            nxt,
            f"expected a frame time from {shortest:g} s ({1 / shortest:g} fps) to {longest:g} s, "
            f"found {value!r}",
        )
    channels = _parse_rows(lines, nxt, n_frames, hierarchy.n_channels, source)
    with np.errstate(over="ignore", invalid="ignore"):  # checked just below
        positions = forward_kinematics(hierarchy, channels)
        bad = ~(np.abs(positions) <= LARGEST).all(axis=(1, 2))  # NaN is bad too
    if bad.any():
        frame = int(np.argmax(bad))
        raise BvhError(
            source,
            _row_line(lines, nxt, frame),
            f"frame {frame}: joint positions beyond ±{LARGEST:g} file units "
            "(an OFFSET or a position channel out of range)",
        )
    return Motion(source, hierarchy, channels, frame_time, positions)


#: the largest joint coordinate a clip may have, in file units (a kilometre in microns)
LARGEST = 1e9


def _row_line(lines: list[bytes], first: int, frame: int) -> int:
    """The 1-based line of motion row ``frame`` (blank lines are not rows)."""
    seen = 0
    for index in range(first, len(lines)):
        if lines[index].strip():
            if seen == frame:
                return index + 1
            seen += 1
    return len(lines)  # pragma: no cover  (the rows were read from these lines)


def _parse_rows(
    lines: list[bytes], first: int, n_frames: int, width: int, source: str
) -> np.ndarray:
    """Read the rows of ``width`` finite numbers starting at line index ``first``: the
    ``n_frames`` that 'Frames:' says, or more where the file has more (all read, with a
    warning: Rokoko's exports, among others, write one row more than they count).

    numpy's C reader does the work; when it refuses, or there are fewer rows, a slow
    scan finds the line to name in the error.
    """
    longest = 256 + width * MAX_VALUE_BYTES  # what numpy may be given to read, per row
    for index in range(first, len(lines)):
        if len(lines[index]) > longest:
            raise BvhError(
                source, index + 1, f"a motion row of {len(lines[index])} bytes: {width} values "
                f"take at most {longest}",
            )  # fmt: skip
    body = b"\n".join(lines[first:])
    if not body.strip():
        if n_frames:
            _locate_bad_row(lines, first, n_frames, width, source)
        return np.zeros((0, width))
    try:
        values = np.loadtxt(
            io.BytesIO(body), dtype=np.float64, comments=None, ndmin=2, encoding="latin-1"
        )
    except ValueError:
        values = None
    if values is not None and values.size == 0:
        values = values.reshape(0, width)
    if (
        values is None
        or values.shape[1:] != (width,)
        or values.shape[0] < n_frames
        or not np.isfinite(values).all()
    ):
        _locate_bad_row(lines, first, n_frames, width, source)  # raises
    assert values is not None
    if values.shape[0] > n_frames:
        log.warning(
            "%s: 'Frames:' says %d, the motion has %d rows: all %d read",
            source, n_frames, values.shape[0], values.shape[0],
        )  # fmt: skip
    return values


def _locate_bad_row(lines: list[bytes], first: int, n_frames: int, width: int, source: str) -> None:
    """Slow path: name the line, frame and value that broke the motion section."""
    frame = 0
    for index in range(first, len(lines)):
        row = lines[index].split()
        if not row:
            continue
        if len(row) != width:
            raise BvhError(
                source, index + 1, f"expected {width} values in frame {frame}, found {len(row)}"
            )
        for col, tok in enumerate(row):
            try:
                ok = np.isfinite(float(tok))
            except ValueError:
                ok = False
            if not ok:
                text = tok.decode("utf-8", errors="replace")
                raise BvhError(
                    source,
                    index + 1,
                    f"expected a finite number for value {col} of frame {frame}, found {text!r}",
                )
        frame += 1
    if frame < n_frames:
        raise BvhError(
            source,
            len(lines),
            f"truncated motion: expected {n_frames} frames as 'Frames:' says, found {frame}",
        )
    raise BvhError(source, None, "expected a motion section numpy can read")  # pragma: no cover


#: bytes of the largest BVH text read, plain or inflated from gzip: an hour of a 31-joint
#: skeleton at 30 fps, or 15 minutes at 120 fps, is about half of it. A gzip file is inflated
#: a chunk at a time and refused as it passes this, so that a "bomb" (a gigabyte of zeros
#: in a megabyte) never takes more memory than a file of this size
MAX_BVH_BYTES = 128 << 20
#: bytes of a gzip file read (and at most inflated) at a time
GZIP_CHUNK = 1 << 20
#: bytes of inflated text a gzip file may state and be inflated into memory at once; one that
#: states more is inflated twice, first only counted, so that a bomb costs time, not memory
GZIP_DIRECT = 16 << 20


def _too_large(path: Path, what: str) -> BvhError:
    return BvhError(
        str(path), None, f"{what} more than {MAX_BVH_BYTES >> 20} MiB of BVH text, the most read"
    )


class _OverLimit(Exception):
    pass


def _inflated(f, limit: int, keep: bool) -> tuple[int, list[bytes]]:
    """Inflate the gzip file ``f`` from its start, every member: the byte count and (``keep``)
    the chunks, at most :data:`GZIP_CHUNK` bytes each; :class:`_OverLimit` past ``limit``."""
    f.seek(0)
    chunks: list[bytes] = []
    total = members = 0
    d = zlib.decompressobj(wbits=31)
    pending, started = b"", False  # started: the member being inflated has had bytes
    while True:
        if not pending:
            pending = f.read(GZIP_CHUNK)
            if not pending:
                if started or members == 0:
                    raise EOFError("the file ends before the end of its compressed data")
                return total, chunks
        started = True
        piece = d.decompress(pending, min(limit + 1 - total, GZIP_CHUNK))
        total += len(piece)
        if total > limit:
            raise _OverLimit
        if keep and piece:
            chunks.append(piece)
        pending = d.unconsumed_tail
        if d.eof:  # a member ends: another may follow (gzip's concatenated members)
            members += 1
            pending, started = d.unused_data + pending, False
            d = zlib.decompressobj(wbits=31)
            if pending.startswith(b"\x00"):  # zero padding after the last member
                return total, chunks


def _inflate(path: Path, f) -> bytes:
    """The gzip file ``f`` inflated, refused past :data:`MAX_BVH_BYTES` with no more memory
    than its own inflated size. A member's last four bytes say its size (zlib checks them),
    so a file of one member that says at most :data:`GZIP_DIRECT` is inflated at most to
    what it says; one that says more, or has several members, is inflated twice, its bytes
    counted first."""
    f.seek(0, 2)
    if f.tell() < 18:  # a gzip header and trailer
        raise EOFError("too short for a gzip file")
    f.seek(-4, 2)
    stated = int.from_bytes(f.read(4), "little")  # the last member's size, mod 2**32
    try:
        if stated > GZIP_DIRECT:  # large, or a truncated file's last bytes: counted first
            raise _OverLimit
        _, chunks = _inflated(f, stated, keep=True)
    except _OverLimit:  # several members (or a trailer that lies: zlib says so at its end)
        try:
            total, _ = _inflated(f, MAX_BVH_BYTES, keep=False)
        except _OverLimit:
            raise _too_large(path, "inflates to") from None
        _, chunks = _inflated(f, total, keep=True)
    return b"".join(chunks)


def read_bvh_bytes(path: str | Path) -> bytes:
    """The bytes of a ``.bvh`` file, inflated when it is gzip (by magic, not by name), at
    most :data:`MAX_BVH_BYTES` of them: ``BvhError`` for a file that would give more."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            if f.read(2) == b"\x1f\x8b":
                try:
                    return _inflate(path, f)
                except (OSError, EOFError, zlib.error) as exc:
                    raise BvhError(str(path), None, f"expected a valid gzip file: {exc}") from exc
            if path.stat().st_size > MAX_BVH_BYTES:
                raise _too_large(path, "holds")
            f.seek(0)
            return f.read()
    except OSError as exc:
        raise BvhError(str(path), None, f"cannot read the file: {exc.strerror or exc}") from exc


def load_bvh(path: str | Path) -> Motion:
    """Load a ``.bvh`` or ``.bvh.gz`` file: hierarchy, channels and world positions (paper eq. 1)."""
    return parse_bvh(read_bvh_bytes(path), str(path))
