"""Untrusted text made safe for a terminal or a log line.

Performer names, labels, clip names and addresses come from the wire or from files that
someone else wrote. Printed raw, an ESC starts a terminal control sequence (clear the
screen, set the window title), a CR overwrites the line before it, and a ``\\n`` forges a
log line of its own. :func:`printable` shows every such character as an escape and cuts
long text, saying how long it was::

    >>> printable("bob\\x1b[2J")
    'bob\\\\x1b[2J'
    >>> printable("a" * 100, limit=8)
    'aaaaaaaa… (100 chars)'
"""

from __future__ import annotations

import re

#: characters shown longest in a terminal line or a log line; longer text is cut, its length said
LIMIT = 64

# C0 and C1 controls, DEL, and the bidirectional overrides and isolates (which reorder what
# a terminal shows after them: "Trojan Source"), the line and paragraph separators, and
# the zero-width characters that hide text between visible ones
_UNSAFE = re.compile("[\x00-\x1f\x7f-\x9f\u061c\u200b-\u200f\u2028-\u202e\u2066-\u2069\ufeff]")


def _escape(m: re.Match) -> str:
    code = ord(m.group())
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}"


def printable(text: object, limit: int = LIMIT) -> str:
    """``text`` (anything: ``str()`` of it) with control and reordering characters shown as
    escapes (``\\x1b``, ``\\u202e``), a backslash doubled so that an escape cannot be faked,
    and cut to ``limit`` characters of the original, its length then said."""
    s = text if isinstance(text, str) else str(text)
    cut = len(s) > limit
    head = s[:limit] if cut else s
    shown = _UNSAFE.sub(_escape, head.replace("\\", "\\\\"))
    return f"{shown}… ({len(s)} chars)" if cut else shown
