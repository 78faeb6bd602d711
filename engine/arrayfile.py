"""A file of named arrays behind a JSON header, read memory-mapped and without pickle.

The library's file since version 3 (an ``.npz`` before: compressed, so every byte was
inflated on load, 7.5 s of a million segments' 27)::

    magic         8 bytes   b"MOCAPARR"
    header size   uint64    little-endian
    header CRC-32 uint32    little-endian
    header        UTF-8 JSON: the caller's object, with "arrays": {name: {"dtype", "shape",
                  "offset", "crc32"}} added
    arrays        raw bytes, each at its offset (a multiple of 64 from the file's start)

An array is a read-only view of the mapped file, so a large library costs the pages its
queries touch; the header's CRC-32 and each array's are checked on load, so a damaged
file is refused (the padding between them alone is not checked).
"""

from __future__ import annotations

import json
import math
import mmap
import struct
import zlib
from pathlib import Path
from typing import BinaryIO

import numpy as np

MAGIC = b"MOCAPARR"
ALIGN = 64
_SIZE = struct.Struct("<QI")  # the header's size and CRC-32
#: the dtypes an array may have (no object arrays: nothing is unpickled)
DTYPES = ("|u1", "|i1", "<i4", "<i8", "<f4", "<f8")
#: a header larger than this is not one this program wrote (a million clips take ~10 KB)
MAX_HEADER = 64 << 20


class ArrayFileError(ValueError):
    """The file is not an array file, or is truncated or damaged (the message says which)."""


def _padded(n: int) -> int:
    return -(-n // ALIGN) * ALIGN


def write_arrays(fh: BinaryIO, header: dict, arrays: dict[str, np.ndarray]) -> None:
    """Write ``header`` and ``arrays`` (little-endian, C order) to ``fh``."""
    laid, at = {}, 0
    ready: dict[str, tuple[int, memoryview]] = {}
    for name, a in arrays.items():
        a = np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<"))
        if a.dtype.str not in DTYPES:
            raise TypeError(f"array {name}: {a.dtype} is not one of {DTYPES}")
        raw = a.reshape(-1).view(np.uint8).data
        ready[name] = (at, raw)
        laid[name] = {"dtype": a.dtype.str, "shape": list(a.shape), "offset": at,
                      "crc32": zlib.crc32(raw)}  # fmt: skip
        at = _padded(at + a.nbytes)
    # offsets are from the arrays' start; the header's size is known only with them in it
    text = json.dumps({**header, "arrays": laid}).encode("utf-8")
    base = _padded(len(MAGIC) + _SIZE.size + len(text))
    fh.write(MAGIC + _SIZE.pack(len(text), zlib.crc32(text)) + text)
    fh.write(bytes(base - len(MAGIC) - _SIZE.size - len(text)))
    written = 0
    for offset, raw in ready.values():
        fh.write(bytes(offset - written))
        fh.write(raw)
        written = offset + len(raw)


def is_array_file(head: bytes) -> bool:
    return head.startswith(MAGIC)


def read_arrays(path: Path) -> tuple[dict, dict[str, np.ndarray]]:
    """The header and the arrays of ``path``, mapped read-only. ``OSError`` if it cannot be
    read; :class:`ArrayFileError` if it is not an array file, or truncated or damaged;
    ``RecursionError`` from a header nested too deeply."""
    with open(path, "rb") as fh:
        size = fh.seek(0, 2)
        if size < len(MAGIC) + _SIZE.size:
            raise ArrayFileError("truncated (shorter than its magic and header size)")
        mapped = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
    return _arrays(mapped, size)


def _arrays(mapped: mmap.mmap, size: int) -> tuple[dict, dict[str, np.ndarray]]:
    if mapped[: len(MAGIC)] != MAGIC:
        raise ArrayFileError("not an array file (no magic)")
    n, crc = _SIZE.unpack_from(mapped, len(MAGIC))
    start = len(MAGIC) + _SIZE.size
    if n > MAX_HEADER or start + n > size:
        raise ArrayFileError(f"truncated or corrupt (a header of {n} bytes in a file of {size})")
    text = mapped[start : start + n]
    if zlib.crc32(text) != crc:
        raise ArrayFileError("corrupt (its header fails its CRC-32)")
    try:
        header = json.loads(text.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ArrayFileError(f"corrupt (its header is not JSON: {exc})") from None
    if not isinstance(header, dict):
        raise ArrayFileError(f"corrupt (its header is a JSON {type(header).__name__})")
    base = _padded(start + n)
    buffer = memoryview(mapped)
    arrays = {}
    try:
        laid = header.pop("arrays")
        for name, spec in laid.items():
            shape, offset = spec["shape"], spec["offset"]
            if spec["dtype"] not in DTYPES or not all(
                isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in [offset, *shape]
            ):
                raise ArrayFileError(f"corrupt (array {name}: {spec} is not an array's place)")
            dtype = np.dtype(spec["dtype"])
            nbytes = dtype.itemsize * math.prod(shape)  # Python ints: no overflow
            if base + offset + nbytes > size:
                raise ArrayFileError(f"truncated (array {name} ends past the file's end)")
            raw = buffer[base + offset : base + offset + nbytes]
            if zlib.crc32(raw) != spec["crc32"]:
                raise ArrayFileError(f"corrupt (array {name} fails its CRC-32)")
            arrays[name] = np.frombuffer(raw, dtype=dtype).reshape(shape)
    except (KeyError, TypeError, AttributeError) as exc:
        raise ArrayFileError(f"corrupt (its header's arrays: {exc!r})") from None
    return header, arrays
