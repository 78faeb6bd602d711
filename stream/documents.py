"""Events as JSON documents: what ``serve --json`` and ``listen --json`` print, one object a
line, from the recognizer's events or from the OSC messages a service sends.

Shapes (stable; keys may be added, never renamed or removed)::

    {"performer", "kind": "label", "label", "confidence", "t"}
    {"performer", "kind": "match", "t", "knn": {"label", "confidence"}, "matches", "stats", ...}
    {"performer", "kind": "state", "state"}
    {"performer", "kind": "keyspace", "joint", "code", "t", "frame"}
    {"performer", "kind": "pose", "t", "frame", "joints"}      (16 [x, y, z], leg lengths)
    {"performer", "kind": "health", "fps", "frames_in", "frames", "dropped", "queued",
     "refused", "worker"}

Poses and health are sent only for a live view (``serve --poses``, the board): a
listener that did not ask for them (``listen``) skips them.

Over OSC a label carries no time (``"t": null``) and a match only what its bundle's
messages carry (:func:`mocaprec.stream.wire.osc_match`).

A listener takes what arrives as untrusted input: :func:`checked_document` holds every
document to these shapes (types, finite numbers, a wire performer name, at most
:data:`MAX_MATCHES` matches and :data:`MAX_TEXT` characters of text) and raises
:class:`mocaprec.stream.wire.WireError` for one that is not, so that one bad message is counted and
skipped and the next good one is read.
"""

from __future__ import annotations

import json
import math

from mocaprec.engine.session import KeyspaceChange, PoseChange
from mocaprec.engine.skeleton import N_MODEL
from mocaprec.stream import wire
from mocaprec.stream.recognizer import Event, HealthEvent, LabelEvent, MatchEvent

#: the kinds of event a listener takes unless it asks for the live view's too
KINDS = ("label", "match", "state", "keyspace")
#: what a live view (the board) takes besides: a pose a frame or so, health once a second
VIEW_KINDS = ("pose", "health")


def event_document(event: Event) -> dict:
    """The ``--json`` line of an event (the same shape ``listen --json`` prints)."""
    if isinstance(event, LabelEvent):
        return {
            "performer": event.performer,
            "kind": "label",
            "label": event.label,
            "confidence": round(event.confidence, 6),
            "t": event.t,
        }
    if isinstance(event, MatchEvent):
        return {"performer": event.performer, "kind": "match", **event.doc}
    if isinstance(event, KeyspaceChange):
        e = event
        return {"performer": e.performer, "kind": "keyspace", "joint": e.joint, "code": e.code,
                "t": e.start, "frame": e.frame}  # fmt: skip
    if isinstance(event, PoseChange):
        pose = event
        return {"performer": pose.performer, "kind": "pose", "t": pose.t, "frame": pose.frame,
                "joints": pose.joints.astype(float).round(3).tolist()}  # fmt: skip
    if isinstance(event, HealthEvent):
        h = event
        return {"performer": h.performer, "kind": "health", "fps": h.fps,
                "frames_in": h.frames_in, "frames": h.frames, "dropped": h.dropped,
                "queued": h.queued, "refused": h.refused, "worker": h.worker}  # fmt: skip
    return {"performer": event.performer, "kind": "state", "state": event.state}


def osc_documents(data: bytes, prefix: str = wire.MQTT_OUT) -> list[dict]:
    """Documents of the recognizer messages in one datagram (a query's bundle is one
    ``match``), each checked (:func:`checked_document`): ``WireError`` for any that is not
    the wire's."""
    return [checked_document(doc) for doc in _osc_documents(data, prefix)]


def _osc_documents(data: bytes, prefix: str) -> list[dict]:
    docs: list[dict] = []
    match: dict | None = None
    for performer, kind, args in wire.decode_output(data, prefix):
        if kind == "label":
            _osc_arguments(performer, kind, args, "sf")
            docs.append(
                {
                    "performer": performer,
                    "kind": "label",
                    "label": args[0],
                    "confidence": args[1],
                    "t": None,
                }
            )
        elif kind == "state":
            _osc_arguments(performer, kind, args, "s")
            docs.append({"performer": performer, "kind": "state", "state": args[0]})
        elif kind == "keyspace":
            _osc_arguments(performer, kind, args, "sidi")
            keys = ("joint", "code", "t", "frame")
            docs.append(
                {"performer": performer, "kind": "keyspace", **dict(zip(keys, args, strict=True))}
            )
        elif kind == "knn":
            _osc_arguments(performer, kind, args, "sf")
            match = {
                "performer": performer,
                "kind": "match",
                "knn": {"label": args[0], "confidence": args[1]},
                "matches": [],
            }
            docs.append(match)
        elif kind == "match" and match is not None:
            _osc_arguments(performer, kind, args, "isfs")
            if len(match["matches"]) >= MAX_MATCHES:
                raise wire.WireError("size", f"{performer}: more than {MAX_MATCHES} matches")
            match["matches"].append({"clip": args[1], "label": args[3], "distance": args[2]})
        elif kind == "pose":
            _osc_arguments(performer, kind, args, wire.POSE_TAGS)
            joints = [args[k : k + 3] for k in range(2, 50, 3)]
            docs.append({"performer": performer, "kind": "pose", "t": args[0], "frame": args[1],
                         "joints": joints})  # fmt: skip
        elif kind == "health":
            _osc_arguments(performer, kind, args, wire.HEALTH_TAGS)
            names = ("fps", "frames_in", "frames", "dropped", "queued", "refused", "worker")
            docs.append(
                {"performer": performer, "kind": "health", **dict(zip(names, args, strict=True))}
            )
        elif kind == "stats" and match is not None:
            _osc_arguments(performer, kind, args, "iiiifd")
            fields = ("candidates", "joint_distances", "dtw_cells", "frames", "seconds", "t")
            stats = dict(zip(fields, args, strict=False))
            match["t"] = stats.pop("t", None)
            match["stats"] = stats
    return docs


#: the most matches a listener takes in one document, and the most characters of one text
#: field (a label, a clip name, a state); a service sends ``--top`` (10 at most) clips, and
#: names of 64 characters
MAX_MATCHES = 100
MAX_TEXT = 1024
#: bytes of the largest event payload a listener reads: a match of :data:`MAX_MATCHES` clips
#: with long paths fits many times over
MAX_EVENT_PAYLOAD = 256 * 1024


_TAG_TYPES = {"s": str, "i": int, "f": float, "d": float}


def _osc_arguments(performer: str, kind: str, args: list, tags: str) -> None:
    """``WireError`` unless ``args`` are of the OSC type ``tags`` (``sf``: a string and a
    float; an ``f`` or ``d`` reads as a float, an ``i`` or ``h`` as an int)."""
    types = [_TAG_TYPES[t] for t in tags]
    if len(args) != len(types) or not all(type(a) is t for a, t in zip(args, types, strict=False)):
        got = ", ".join(type(a).__name__ for a in args)
        raise wire.WireError(
            "arguments", f"{performer}/{kind}: expected ,{tags}, got {got or 'no arguments'}"
        )


def _text(doc: dict, key: str, where: str) -> str:
    value = doc.get(key)
    if not isinstance(value, str):
        raise wire.WireError("arguments", f"{where}: {key} is not a string")
    if len(value) > MAX_TEXT:
        raise wire.WireError("size", f"{where}: {key} is {len(value)} characters long")
    return value


def _number(doc: dict, key: str, where: str, *, optional: bool = False) -> None:
    value = doc.get(key)
    if value is None and optional:
        return
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise wire.WireError("arguments", f"{where}: {key} is not a number")
    if not math.isfinite(value):
        raise wire.WireError("nan", f"{where}: {key} is {value}")


def _whole(doc: dict, key: str, where: str) -> None:
    value = doc.get(key)
    if isinstance(value, bool) or not isinstance(value, int):
        raise wire.WireError("arguments", f"{where}: {key} is not a whole number")


def checked_document(doc: object) -> dict:
    """``doc`` if it has the shape of its kind (the module docstring), else ``WireError``
    with a reason (``arguments``, ``performer``, ``size``, ``nan``, ``kind``). Keys beyond the
    shape are kept: a newer service may add them."""
    if not isinstance(doc, dict):
        raise wire.WireError("arguments", "an event is not a JSON object")
    performer = doc.get("performer")
    if not isinstance(performer, str):
        raise wire.WireError("performer", "an event names no performer")
    wire.check_performer(performer)
    kind = doc.get("kind")
    where = f"{performer}/{kind}"
    if kind == "label":
        _text(doc, "label", where)
        _number(doc, "confidence", where)
        _number(doc, "t", where, optional=True)
    elif kind == "state":
        _text(doc, "state", where)
    elif kind == "keyspace":
        _text(doc, "joint", where)
        _whole(doc, "code", where)
        _number(doc, "t", where, optional=True)
        _whole(doc, "frame", where)
    elif kind == "match":
        knn = doc.get("knn")
        if not isinstance(knn, dict):
            raise wire.WireError("arguments", f"{where}: knn is not an object")
        _text(knn, "label", where + " knn")
        _number(knn, "confidence", where + " knn")
        matches = doc.get("matches")
        if not isinstance(matches, list):
            raise wire.WireError("arguments", f"{where}: matches is not a list")
        if len(matches) > MAX_MATCHES:
            raise wire.WireError("size", f"{where}: {len(matches)} matches")
        for m in matches:
            if not isinstance(m, dict):
                raise wire.WireError("arguments", f"{where}: a match is not an object")
            _text(m, "clip", where + " match")
            _text(m, "label", where + " match")
            _number(m, "distance", where + " match")
        _number(doc, "t", where, optional=True)
        if "stats" in doc and not isinstance(doc["stats"], dict):
            raise wire.WireError("arguments", f"{where}: stats is not an object")
    elif kind in VIEW_KINDS:
        _check_view(doc, kind, where)
    else:
        raise wire.WireError("kind", f"{performer}: an event of unknown kind")
    return doc


def _check_view(doc: dict, kind: str, where: str) -> None:
    """A live view's ``pose`` (16 finite [x, y, z]) or ``health`` document, to its shape."""
    if kind == "health":
        _number(doc, "fps", where)
        for key in ("frames_in", "frames", "dropped", "queued", "refused"):
            _whole(doc, key, where)
        _text(doc, "worker", where)
        return
    _number(doc, "t", where)
    _whole(doc, "frame", where)
    joints = doc.get("joints")
    if not (isinstance(joints, list) and len(joints) == N_MODEL):
        raise wire.WireError("arguments", f"{where}: joints are not {N_MODEL} points")
    for point in joints:
        if not (isinstance(point, list) and len(point) == 3):
            raise wire.WireError("arguments", f"{where}: a joint is not [x, y, z]")
        for k in range(3):
            _number({"x": point[k]}, "x", where + " joint")


def mqtt_document(topic: str, payload: bytes, prefix: str = wire.MQTT_OUT) -> dict | None:
    """The document of one message on ``<prefix>/<performer>/<kind>``, checked
    (:func:`checked_document`); None for an empty payload (a retained message cleared).
    ``WireError`` for a payload over :data:`MAX_EVENT_PAYLOAD`, not UTF-8, not JSON, or of
    another shape."""
    head, _, rest = topic.rpartition("/")
    performer, kind = head.rpartition("/")[2], rest
    if not topic.startswith(prefix + "/"):
        raise wire.WireError("address", f"{topic!r}: not under {prefix}/")
    if len(payload) > MAX_EVENT_PAYLOAD:
        raise wire.WireError(
            "size",
            f"{performer}/{kind}: a payload of {len(payload)} bytes (at most {MAX_EVENT_PAYLOAD})",
        )
    if not payload:
        return None
    try:
        text = payload.decode()
    except UnicodeDecodeError:
        raise wire.WireError("utf8", f"{performer}/{kind}: the payload is not UTF-8") from None
    if kind == "state":
        return checked_document({"performer": performer, "kind": "state", "state": text})
    try:
        body = json.loads(text)
    except (ValueError, RecursionError):
        raise wire.WireError("json", f"{performer}/{kind}: the payload is not JSON") from None
    if not isinstance(body, dict):
        raise wire.WireError("arguments", f"{performer}/{kind}: the payload is not a JSON object")
    return checked_document({**body, "performer": performer, "kind": kind})
