"""mocaprec's engine: pure computation on motion, no sockets and no asyncio.

BVH loading and forward kinematics (:func:`load_bvh`), the 16-joint model
(:func:`map_skeleton`), temporal-spatial features (:func:`space_codes`,
:class:`PartitionScheme`), keyspaces (:func:`keyspaces`) and their online form
(:class:`OnlineKeyspaces`). Method: Xiang, Zhuang, Wu, "Data-driven automatic
generation of decision tree for motion retrieval with temporal-spatial
features" (§3).
"""

from mocaprec.engine.bvh import Hierarchy, Motion, load_bvh, parse_bvh, parse_hierarchy
from mocaprec.engine.clip import ClipFeatures, clip_features, load_clip
from mocaprec.engine.errors import BvhError, LibraryError, MocapError, SkeletonError, TransportError
from mocaprec.engine.features import BodyParams, PartitionScheme, code_bits, space_codes
from mocaprec.engine.keyspaces import JointKeyspaces, Keyspaces, keyspaces
from mocaprec.engine.kinematics import forward_kinematics
from mocaprec.engine.online import ChannelPositions, KeyspaceEvent, OnlineChannels, OnlineKeyspaces
from mocaprec.engine.skeleton import (
    MODEL_JOINTS,
    SkeletonMap,
    detect_up_axis,
    leg_length_from_offsets,
    leg_length_from_positions,
    load_mapping,
    map_hierarchy,
    map_skeleton,
)

__all__ = [
    "MODEL_JOINTS",
    "BodyParams",
    "BvhError",
    "ChannelPositions",
    "ClipFeatures",
    "Hierarchy",
    "JointKeyspaces",
    "KeyspaceEvent",
    "Keyspaces",
    "LibraryError",
    "MocapError",
    "Motion",
    "OnlineChannels",
    "OnlineKeyspaces",
    "PartitionScheme",
    "SkeletonError",
    "SkeletonMap",
    "TransportError",
    "clip_features",
    "code_bits",
    "detect_up_axis",
    "forward_kinematics",
    "keyspaces",
    "leg_length_from_offsets",
    "leg_length_from_positions",
    "load_bvh",
    "load_clip",
    "load_mapping",
    "map_hierarchy",
    "map_skeleton",
    "parse_bvh",
    "parse_hierarchy",
    "space_codes",
]
