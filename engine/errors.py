"""The project's error tree.

::

    MocapError                  anything mocaprec raises on purpose
    ├── BvhError                a BVH file or text that does not parse (file, line, expectation)
    ├── SkeletonError           a skeleton that cannot be mapped onto the 16-joint model
    ├── LibraryError            a clip library that cannot be read or written
    └── TransportError          a socket, broker or wire-format failure

Callers that want "any mocaprec failure" catch ``MocapError``; everything else
that escapes is a bug.
"""

from __future__ import annotations


class MocapError(Exception):
    """Base class of every error mocaprec raises on purpose."""


class BvhError(MocapError, ValueError):
    """A BVH file that does not parse.

    ``source`` is the file (or a description of the text), ``line`` the 1-based
    line number where the problem was found (``None`` when it concerns the
    whole file), and the message says what was expected there.
    """

    def __init__(self, source: str, line: int | None, message: str) -> None:
        self.source = source
        self.line = line
        self.reason = message
        where = f"{source}:{line}" if line is not None else source
        super().__init__(f"{where}: {message}")


class SkeletonError(MocapError, ValueError):
    """A skeleton that cannot be mapped onto the 16-joint model."""


class LibraryError(MocapError):
    """A clip library that is truncated, corrupt, of a newer format, or unwritable."""


class TransportError(MocapError):
    """A transport (OSC, MQTT) or wire-format failure."""
