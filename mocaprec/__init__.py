"""mocaprec: streaming real-time motion recognition with temporal-spatial keyspaces.

The public API in one place; it is built on three packages, imported one way
(``mocaprec -> replay -> stream -> engine``): :mod:`engine` (pure computation on
motion: BVH, the 16-joint model, space codes, keyspaces, DTW, the tree, the
rules), :mod:`stream` (the wire format, OSC and MQTT, per-performer sessions,
the :class:`Recognizer` and the service) and :mod:`replay` (BVH files played as
live streams). The command line is :mod:`mocaprec.cli`.

>>> import mocaprec
>>> lib = mocaprec.load_library(mocaprec.library_path("demo"))
>>> clip = mocaprec.load_clip(mocaprec.sample_path("run-2"), lib.scheme)
>>> mocaprec.query_frames(lib, clip, 0, 60).label
'run'
"""

from mocaprec.engine.bvh import Motion, load_bvh
from mocaprec.engine.clip import ClipFeatures, clip_features, load_clip
from mocaprec.engine.errors import BvhError, LibraryError, MocapError, SkeletonError, TransportError
from mocaprec.engine.evaluation import Evaluation, evaluate, query_frames
from mocaprec.engine.library import (
    Library,
    build_library,
    clip_motion,
    clip_sequences,
    load_library,
    save_library,
    window_ranges,
)
from mocaprec.engine.retrieval import Match, QueryResult, QueryStats, query
from mocaprec.engine.samples import library_path, sample_path
from mocaprec.engine.semantics import hand_rises, label_timeline, query_rule
from mocaprec.engine.training import TrainSettings, train
from mocaprec.replay.player import ReplaySettings, replay
from mocaprec.stream.recognizer import LabelEvent, MatchEvent, NearClip, Recognizer, StateEvent
from mocaprec.stream.service import Service, ServiceSettings
from mocaprec.stream.session import SessionSettings

__version__ = "0.2.0"

__all__ = [
    "BvhError",
    "ClipFeatures",
    "Evaluation",
    "LabelEvent",
    "Library",
    "LibraryError",
    "Match",
    "MatchEvent",
    "MocapError",
    "Motion",
    "NearClip",
    "QueryResult",
    "QueryStats",
    "Recognizer",
    "ReplaySettings",
    "Service",
    "ServiceSettings",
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
    "evaluate",
    "hand_rises",
    "label_timeline",
    "library_path",
    "load_bvh",
    "load_clip",
    "load_library",
    "query",
    "query_frames",
    "query_rule",
    "replay",
    "sample_path",
    "save_library",
    "train",
    "window_ranges",
]
