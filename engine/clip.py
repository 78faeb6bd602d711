"""A clip from file to keyspaces: mapping, up axis, body scale, codes, keyspaces.

This is the one place where the steps of the data flow are put together for a
whole clip, so that the CLI, the library and the tests all see the same result.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mocaprec.engine.bvh import Motion, load_bvh
from mocaprec.engine.errors import SkeletonError
from mocaprec.engine.features import BodyParams, PartitionScheme, space_codes
from mocaprec.engine.keyspaces import Keyspaces, keyspaces
from mocaprec.engine.root_motion import captured_in_place, root_still, with_root_motion
from mocaprec.engine.skeleton import (
    SkeletonMap,
    axis_vector,
    detect_up_axis,
    knees_bend_backwards,
    leg_length_from_positions,
    leg_length_of,
    load_mapping,
    map_hierarchy,
)

log = logging.getLogger("mocaprec.clip")


@dataclass(frozen=True, eq=False)
class ClipFeatures:
    """A clip's temporal-spatial features.

    ``model_positions`` ``(n_frames, 16, 3)`` in file units; ``up_axis`` like
    ``+y``; ``body`` the up vector, leg length (file units) and fps; ``codes``
    ``(n_frames, 16)`` uint8; ``keyspaces`` per model joint; ``sides_swapped``
    whether the named sides were exchanged because the knees bent backwards
    (:func:`mocaprec.engine.skeleton.knees_bend_backwards`); ``in_place`` whether the clip
    was captured in place and ``model_positions`` travel as its feet step
    (:mod:`mocaprec.engine.root_motion`).
    """

    motion: Motion
    smap: SkeletonMap
    up_axis: str
    body: BodyParams
    scheme: PartitionScheme
    model_positions: np.ndarray
    codes: np.ndarray
    keyspaces: Keyspaces
    sides_swapped: bool = False
    in_place: bool = False


def clip_features(
    motion: Motion,
    scheme: PartitionScheme | None = None,
    *,
    mapping: dict[str, str] | str | Path | None = None,
    up: str | None = None,
    as_captured: bool = False,
) -> ClipFeatures:
    """Features of a loaded clip. ``mapping`` is a dict or a JSON mapping file; ``up`` overrides
    detection. Without a mapping, a clip whose knees bend backwards is read with its sides
    exchanged (a mirrored capture, or sides named from the viewer's side), with a warning;
    a mapping is taken as given. A clip captured in place (treadmill, "in place" game
    animation) is given the root motion its feet make, with a warning. ``as_captured``
    reads the frames as they are (neither), as before either existed."""
    scheme = scheme or PartitionScheme()
    if mapping is not None and not isinstance(mapping, dict):
        mapping = load_mapping(mapping)
    h = motion.hierarchy
    try:
        smap = map_hierarchy(h.names, h.parents, h.is_end_site, mapping)
    except SkeletonError as exc:
        raise SkeletonError(f"{motion.source}: {exc}") from None
    # the head read at an End Site: every node's position (the joints' alone otherwise)
    positions = motion.end_site_positions() if smap.nodes else motion.positions
    model = smap.model_positions(positions)
    if up is None:
        up = detect_up_axis(model) if motion.n_frames else "+y"
    up_vec = axis_vector(up)
    scale = _leg_length(motion, smap, model)
    swapped = not (mapping or as_captured) and knees_bend_backwards(model, up_vec, scale)
    if swapped:
        log.warning(
            "%s: the knees bend backwards with the sides as named (a mirrored capture, or left "
            "and right named from the viewer's side): reading left as right and right as left; "
            "a mapping file or --as-captured reads the names as they are",
            motion.source,
        )
        smap = smap.with_sides_swapped()
        model = smap.model_positions(positions)
    in_place = not as_captured and captured_in_place(model, up_vec, scale, motion.fps)
    if in_place:
        # frames centred on the root (a pose estimator's) lost its height too: the feet give it
        vertical = root_still(model, up_vec, scale)
        log.warning(
            "%s: captured in place (the feet slide under a still root%s): the body is moved "
            "as the supporting foot steps, so that walks travel (--as-captured: not moved)",
            motion.source,
            ", whose height never changes either: its height from the feet too" if vertical else "",
        )
        model = with_root_motion(model, up_vec, scale, vertical)
    body = BodyParams((float(up_vec[0]), float(up_vec[1]), float(up_vec[2])), scale, motion.fps)
    codes = space_codes(model, body, scheme)
    ks = keyspaces(codes, motion.fps, scheme.noise_frames(motion.fps), final=True)
    return ClipFeatures(
        motion, smap, up if len(up) == 2 else "+" + up, body, scheme, model, codes, ks, swapped,
        in_place,
    )  # fmt: skip


def _leg_length(motion: Motion, smap: SkeletonMap, model: np.ndarray) -> float:
    """The leg length from the hierarchy's offsets; from the posed frames where the offsets
    are zero (the bones in position channels: some exporters write every joint with six)."""
    try:
        return leg_length_of(motion.hierarchy, smap)
    except SkeletonError as exc:
        try:
            return leg_length_from_positions(model)
        except SkeletonError:
            raise SkeletonError(
                f"{motion.source}: {exc}, and no frame has legs to measure either"
            ) from None


def load_clip(
    path: str | Path, scheme: PartitionScheme | None = None, **kwargs: Any
) -> ClipFeatures:
    """:func:`load_bvh` then :func:`clip_features`."""
    return clip_features(load_bvh(path), scheme, **kwargs)
