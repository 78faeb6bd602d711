"""Events as JSON documents: what ``serve --json`` and ``listen --json`` print, one object a
line, from the recognizer's events or from the OSC messages a service sends.

Shapes (stable; keys may be added, never renamed or removed)::

    {"performer", "kind": "label", "label", "confidence", "t"}
    {"performer", "kind": "match", "t", "knn": {"label", "confidence"}, "matches", "stats", ...}
    {"performer", "kind": "state", "state"}
    {"performer", "kind": "keyspace", "joint", "code", "t", "frame"}

Over OSC a label carries no time (``"t": null``) and a match only what its bundle's
messages carry (:func:`stream.wire.osc_match`).
"""

from __future__ import annotations

from stream import wire
from stream.recognizer import Event, LabelEvent, MatchEvent
from stream.session import KeyspaceChange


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
    return {"performer": event.performer, "kind": "state", "state": event.state}


def osc_documents(data: bytes, prefix: str = wire.MQTT_OUT) -> list[dict]:
    """Documents of the recognizer messages in one datagram (a query's bundle is one ``match``)."""
    docs: list[dict] = []
    match: dict | None = None
    for performer, kind, args in wire.decode_output(data, prefix):
        if kind == "label":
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
            docs.append({"performer": performer, "kind": "state", "state": args[0]})
        elif kind == "keyspace":
            types = [type(a) for a in args]
            if types != [str, int, float, int]:  # ,sidi
                names = ", ".join(t.__name__ for t in types)
                raise wire.WireError(
                    "arguments", f"{performer}/keyspace: expected ,sidi, got {names}"
                )
            keys = ("joint", "code", "t", "frame")
            docs.append(
                {"performer": performer, "kind": "keyspace", **dict(zip(keys, args, strict=True))}
            )
        elif kind == "knn":
            match = {
                "performer": performer,
                "kind": "match",
                "knn": {"label": args[0], "confidence": args[1]},
                "matches": [],
            }
            docs.append(match)
        elif kind == "match" and match is not None:
            match["matches"].append({"clip": args[1], "label": args[3], "distance": args[2]})
        elif kind == "stats" and match is not None:
            fields = ("candidates", "joint_distances", "dtw_cells", "frames", "seconds", "t")
            stats = dict(zip(fields, args, strict=False))
            match["t"] = stats.pop("t", None)
            match["stats"] = stats
    return docs
