"""mocaprec: streaming real-time motion recognition with temporal-spatial keyspaces.

The public API in one place; it is built on three packages, imported one way
(``mocaprec.replay -> mocaprec.stream -> mocaprec.engine``): :mod:`mocaprec.engine`
(pure computation on motion: BVH, the 16-joint model, space codes, keyspaces, DTW, the
tree, the rules), :mod:`mocaprec.stream` (the wire format, OSC and MQTT, per-performer
sessions, the :class:`Recognizer` and the service) and :mod:`mocaprec.replay` (BVH files
played as live streams). The command line is :mod:`mocaprec.cli`.

>>> import mocaprec
>>> lib = mocaprec.load_library(mocaprec.library_path("demo"))
>>> clip = mocaprec.load_clip(mocaprec.sample_path("run-2"), lib.scheme)
>>> mocaprec.query_frames(lib, clip, 0, 60).label
'run'
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # what the names are, for type checkers and the API reference
    from mocaprec.engine.bvh import Motion, load_bvh
    from mocaprec.engine.clip import ClipFeatures, clip_features, load_clip
    from mocaprec.engine.errors import (
        BvhError,
        LibraryError,
        MocapError,
        SkeletonError,
        TransportError,
    )
    from mocaprec.engine.evaluation import Evaluation, evaluate, query_frames
    from mocaprec.engine.keypoints import LAYOUTS as KEYPOINT_LAYOUTS
    from mocaprec.engine.keypoints import model_positions as keypoint_positions
    from mocaprec.engine.library import (
        Library,
        build_library,
        clip_motion,
        clip_sequences,
        load_library,
        save_library,
    )
    from mocaprec.engine.online import OnlineKeyspaces
    from mocaprec.engine.retrieval import Match, QueryResult, QueryStats, query
    from mocaprec.engine.samples import library_path, sample_path
    from mocaprec.engine.semantics import hand_rises, label_timeline, query_rule
    from mocaprec.engine.session import KeyspaceChange, Session, SessionSettings
    from mocaprec.engine.skeleton import MODEL_JOINTS
    from mocaprec.engine.training import TrainSettings, train
    from mocaprec.engine.windows import WINDOW_HOP, WINDOW_SECONDS, window_ranges
    from mocaprec.replay.player import ReplaySettings
    from mocaprec.stream.recognizer import LabelEvent, MatchEvent, NearClip, Recognizer, StateEvent
    from mocaprec.stream.service import Service, ServiceSettings
    from mocaprec.stream.wire import Frame, decode_osc_message

__version__ = "0.2.0"

#: each public name and the module it is defined in (``module:name`` where the facade
#: names it otherwise): imported when first used, so that ``import mocaprec`` (and the
#: CLI's start) does not load numba, faiss or aiomqtt for a command that needs none of them
_EXPORTS = {
    "KEYPOINT_LAYOUTS": "mocaprec.engine.keypoints:LAYOUTS",
    "keypoint_positions": "mocaprec.engine.keypoints:model_positions",
    "OnlineKeyspaces": "mocaprec.engine.online",
    "KeyspaceChange": "mocaprec.engine.session",
    "Session": "mocaprec.engine.session",
    "MODEL_JOINTS": "mocaprec.engine.skeleton",
    "decode_osc_message": "mocaprec.stream.wire",
    "Motion": "mocaprec.engine.bvh",
    "load_bvh": "mocaprec.engine.bvh",
    "ClipFeatures": "mocaprec.engine.clip",
    "clip_features": "mocaprec.engine.clip",
    "load_clip": "mocaprec.engine.clip",
    "BvhError": "mocaprec.engine.errors",
    "LibraryError": "mocaprec.engine.errors",
    "MocapError": "mocaprec.engine.errors",
    "SkeletonError": "mocaprec.engine.errors",
    "TransportError": "mocaprec.engine.errors",
    "Evaluation": "mocaprec.engine.evaluation",
    "evaluate": "mocaprec.engine.evaluation",
    "query_frames": "mocaprec.engine.evaluation",
    "Library": "mocaprec.engine.library",
    "build_library": "mocaprec.engine.library",
    "clip_motion": "mocaprec.engine.library",
    "clip_sequences": "mocaprec.engine.library",
    "load_library": "mocaprec.engine.library",
    "save_library": "mocaprec.engine.library",
    "Match": "mocaprec.engine.retrieval",
    "QueryResult": "mocaprec.engine.retrieval",
    "QueryStats": "mocaprec.engine.retrieval",
    "query": "mocaprec.engine.retrieval",
    "library_path": "mocaprec.engine.samples",
    "sample_path": "mocaprec.engine.samples",
    "hand_rises": "mocaprec.engine.semantics",
    "label_timeline": "mocaprec.engine.semantics",
    "query_rule": "mocaprec.engine.semantics",
    "TrainSettings": "mocaprec.engine.training",
    "train": "mocaprec.engine.training",
    "WINDOW_HOP": "mocaprec.engine.windows",
    "WINDOW_SECONDS": "mocaprec.engine.windows",
    "window_ranges": "mocaprec.engine.windows",
    "ReplaySettings": "mocaprec.replay.player",
    "LabelEvent": "mocaprec.stream.recognizer",
    "MatchEvent": "mocaprec.stream.recognizer",
    "NearClip": "mocaprec.stream.recognizer",
    "Recognizer": "mocaprec.stream.recognizer",
    "StateEvent": "mocaprec.stream.recognizer",
    "Service": "mocaprec.stream.service",
    "ServiceSettings": "mocaprec.stream.service",
    "SessionSettings": "mocaprec.engine.session",
    "Frame": "mocaprec.stream.wire",
}

__all__ = [
    "KEYPOINT_LAYOUTS",
    "MODEL_JOINTS",
    "WINDOW_HOP",
    "WINDOW_SECONDS",
    "BvhError",
    "ClipFeatures",
    "Evaluation",
    "Frame",
    "KeyspaceChange",
    "LabelEvent",
    "Library",
    "LibraryError",
    "Match",
    "MatchEvent",
    "MocapError",
    "Motion",
    "NearClip",
    "OnlineKeyspaces",
    "QueryResult",
    "QueryStats",
    "Recognizer",
    "ReplaySettings",
    "Service",
    "ServiceSettings",
    "Session",
    "SessionSettings",
    "SkeletonError",
    "StateEvent",
    "TrainSettings",
    "TransportError",
    "__version__",
    "build_library",
    "clip_features",
    "clip_motion",
    "clip_sequences",
    "decode_osc_message",
    "evaluate",
    "hand_rises",
    "keypoint_positions",
    "label_timeline",
    "library_path",
    "load_bvh",
    "load_clip",
    "load_library",
    "query",
    "query_frames",
    "query_rule",
    "sample_path",
    "save_library",
    "train",
    "window_ranges",
]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'mocaprec' has no attribute {name!r}")
    module, _, attribute = module.partition(":")
    value = getattr(importlib.import_module(module), attribute or name)
    globals()[name] = value  # the next use is a plain attribute
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})
