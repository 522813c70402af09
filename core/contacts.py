"""Faces cut along the outlines of what rests on them or hangs just off them (Baum et al. 1991).

A patch is one value. Where a panel hangs a millimetre under a ceiling, or a box stands
on a floor, the patches that straddle the outline mix two kinds of place: the covered
part (lit through the gap at a millimetre, or buried under the box) and the open part.
Constant over the patch, the covered part's light leaves from the open part into the
room — the halo and the leak — or the open part is dimmed by the buried one. Cutting
the patches along the outline of every nearly coplanar face within a small gap in front
of them separates the two, so each piece sees what its own place sees.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from . import clipping, face_pairs
from .polygons import convex_faces, triangulate
from .rows import unique_rows
from .scene import CheckedScene

# Faces count as resting on (or hanging just off) each other when their planes are
# within this share of the patch size and their normals within ~2.5°.
GAP_SHARE = 0.01
# Within this share when either face emits. A two-sided emitter lights the face behind it
# at full strength (E = π·L through any gap), so a patch across its outline sends that
# light into the room at gaps far wider than GAP_SHARE: the Cornell box with an Emission
# lamp 0.8 mm under its ceiling (a medium patch is 4 cm) came out +9.6 % against Cycles,
# and the room just outside the outline sees only what leaks out at the rim.
EMITTER_GAP_SHARE = 0.5
# A face that passes through another by at most this share of the patch size on one side
# (a box sunk into the floor, a wall poking through the ceiling), and by more on the other,
# is cut along it: the 2 % inset towards its patch's centre took those corners across.
# Deeper crossings (a post through the floor; a sofa's boxes, into each other by a few cm)
# and smaller faces (bevels of modelled furniture, many crossing) keep their patches: at a
# quarter patch the living room's sofa came out +3.3 % against Cycles (+2.1 % before).
SUNK_SHARE = 0.05
PARALLEL = 0.999
# Pieces of less than this share of their patch's area are not kept apart (slivers of
# rounding where an outline runs along a patch edge).
SLIVER = 1e-6
# The cutting tells ``progress`` how far it is at most this often (seconds): each call is
# where a cancelled bake stops, so no longer than this passes between two.
REPORT_SECONDS = 0.05
# Pieces × outlines whose bounds are compared at once (bytes of booleans, twice).
MEETS_CELLS = 1 << 22


def split_at_contacts(pieces: np.ndarray, face: np.ndarray, is_triangle: np.ndarray,
                      checked: CheckedScene, patch_size: float,
                      progress: Callable[[str, int, int], None] | None = None):
    """The front pieces of a subdivision, cut along the outlines of contacting faces.

    Parameters
    ----------
    pieces : (k, 4, d) float64, corners of each piece: position, then d − 3 attributes
        interpolated along with it (texture coordinates); a triangle repeats its last
    face : (k,) int64, the scene face of each piece; is_triangle : (k,) bool
    checked : the scene; patch_size : metres
    progress : called as progress("patches", done, total) over the receiving faces
        searched, then over the pieces cut, at most every REPORT_SECONDS; what it raises
        (a cancelled bake) stops the cutting

    Returns
    -------
    pieces, face, is_triangle, in the same form; uncut pieces unchanged and in order,
    each cut one replaced by its parts (quads and triangles);
    covered : (k',) bool, the pieces under an outline
    """
    pieces, face, is_triangle = _split_at_crossings(pieces, face, is_triangle, checked, SUNK_SHARE * patch_size,
                                                    progress)
    covers = _covers(checked, GAP_SHARE * patch_size, EMITTER_GAP_SHARE * patch_size, progress)
    covered = np.zeros(len(face), bool)
    if not covers:
        return pieces, face, is_triangle, covered
    # Only pieces whose bounds meet an outline's can be cut or lie under it: the others
    # stay as they are without a polygon clipped (a floor of a million pieces under one box).
    work = []
    pieces_of = _pieces_of(face, checked.scene.face_count)
    for receiver, outlines in covers.items():
        frame = _plane_frame(checked.normals[receiver])
        flat_outlines = [_counter_clockwise(outline @ frame.T) for outline in outlines]
        outline_low = np.array([o.min(axis=0) for o in flat_outlines])
        outline_high = np.array([o.max(axis=0) for o in flat_outlines])
        indices = pieces_of(receiver)
        step = max(1, MEETS_CELLS // len(flat_outlines))
        for start in range(0, len(indices), step):                       # (rows, outlines) at a time
            if progress is not None:
                progress("patches", 0, 1)
            rows = indices[start:start + step]
            flat = pieces[rows, :, :3] @ frame.T                           # (rows, 4, 2)
            low, high = flat.min(axis=1), flat.max(axis=1)
            slack = 1e-9 * max(1.0, float(np.abs(flat).max(initial=0.0)))
            meets = np.all((low[:, None] <= outline_high[None] + slack)
                           & (high[:, None] >= outline_low[None] - slack), axis=2)
            for row in np.flatnonzero(meets.any(axis=1)):
                work.append((receiver, frame, rows[row], _packed([flat_outlines[k] for k in np.flatnonzero(meets[row])])))
    out_pieces, out_face, out_covered = [], [], []
    kept = np.ones(len(face), bool)
    tick = _ticks(progress, len(work))
    for done, (receiver, frame, index, packed) in enumerate(work):
        tick(done)
        polygon = pieces[index, :3 if is_triangle[index] else 4]
        parts = _cut(polygon, packed, frame)
        if len(parts) == 1:
            covered[index] = _under(parts[0], packed, frame)
            continue
        kept[index] = False
        area = _area(polygon[:, :3] @ frame.T)
        for part in parts:
            under = _under(part, packed, frame)
            for small in _as_patches(part, frame, SLIVER * area):
                out_pieces.append(small)
                out_face.append(receiver)
                out_covered.append(under)
    tick(len(work), last=True)
    if not out_pieces:
        return pieces, face, is_triangle, covered
    triangle = np.array([len(p) == 3 for p in out_pieces])
    padded = np.array([np.concatenate([p, p[-1:]]) if len(p) == 3 else p for p in out_pieces])
    return (np.concatenate([pieces[kept], padded]), np.concatenate([face[kept], np.array(out_face, np.int64)]),
            np.concatenate([is_triangle[kept], triangle]),
            np.concatenate([covered[kept], np.array(out_covered, bool)]))


def _split_at_crossings(pieces, face, is_triangle, checked: CheckedScene, depth: float, progress=None):
    """Pieces cut along the planes of the faces that pass through them: a box sunk into the
    floor has its sides cut where the floor meets them. The buried part is then pieces of
    its own, whose corners gather under the floor and take no light, as Cycles bakes them;
    in one patch with the open part, the 2 % inset took those corners above the floor (a
    Cycles vertex bake of two boxes sunk 1 mm: +6.6 % on the boxes), and holding them
    there darkened the open part, which the render interpolates (−2.4 %)."""
    crossing = _crossings(checked, depth, progress)
    if not crossing:
        return pieces, face, is_triangle
    scene, normals = checked.scene, checked.normals
    kept = np.ones(len(face), bool)
    out = []
    pieces_of = _pieces_of(face, scene.face_count)
    tick = _ticks(progress, len(crossing))
    for done, (receiver, planes) in enumerate(crossing.items()):
        tick(done)
        frame = _plane_frame(normals[receiver])
        offset = float(normals[receiver] @ scene.vertices[scene.corner_vertices[scene.face_starts[receiver]]])
        indices = pieces_of(receiver)
        box_low = np.array([plane[2] for plane in planes])
        box_high = np.array([plane[3] for plane in planes])
        corners = pieces[indices, :, :3]
        meets = np.all((corners.min(axis=1)[:, None] <= box_high[None])
                       & (corners.max(axis=1)[:, None] >= box_low[None]), axis=2)      # (pieces, planes)
        for row in np.flatnonzero(meets.any(axis=1)):
            index = indices[row]
            polygon = pieces[index, :3 if is_triangle[index] else 4]
            parts = [polygon]
            area = _area(polygon[:, :3] @ frame.T)
            for normal, distance, _, _ in (planes[k] for k in np.flatnonzero(meets[row])):
                direction = frame @ normal
                limit = distance - offset * float(normal @ normals[receiver])
                split = []
                for part in parts:
                    sides = [_clip(part, frame, sign * direction, sign * limit) for sign in (1.0, -1.0)]
                    if all(len(side) >= 3 and _area(side[:, :3] @ frame.T) > SLIVER * area for side in sides):
                        split.extend(sides)
                    else:
                        split.append(part)
                parts = split
            if len(parts) == 1:
                continue
            kept[index] = False
            out.extend((receiver, small) for part in parts for small in _as_patches(part, frame, SLIVER * area))
    tick(len(crossing), last=True)
    if not out:
        return pieces, face, is_triangle
    triangle = np.array([len(p) == 3 for _, p in out])
    padded = np.array([np.concatenate([p, p[-1:]]) if len(p) == 3 else p for _, p in out])
    return (np.concatenate([pieces[kept], padded]),
            np.concatenate([face[kept], np.array([f for f, _ in out], np.int64)]),
            np.concatenate([is_triangle[kept], triangle]))


def _crossings(checked: CheckedScene, depth: float, progress=None) -> dict[int, list[tuple]]:
    """For each face that others pass through by at most ``depth`` on one side and by more
    on the other: (normal, offset, bounds low, high) of the plane of each face crossing it
    (the corners of both on both sides of the other's plane, by more than rounding);
    ``progress`` hears how many faces were searched."""
    scene, normals = checked.scene, checked.normals
    usable = np.flatnonzero(checked.usable)
    if len(usable) < 2:
        return {}
    starts, vertices = scene.face_starts, scene.vertices
    positions = vertices[scene.corner_vertices]
    first, count = starts[usable], np.diff(starts)[usable]
    lows = np.minimum.reduceat(positions, first, axis=0)
    highs = np.maximum.reduceat(positions, first, axis=0)
    facing = normals[usable]
    offsets = np.einsum("fd,fd->f", facing, positions[first])
    tiny = 1e-6 * max(float(np.ptp(vertices, axis=0).max()), 1e-9)
    a, b = face_pairs.near_pairs(lows, highs, tiny, progress=_searched(progress))
    apart = np.abs(np.einsum("pd,pd->p", facing[a], facing[b])) < PARALLEL
    a, b = a[apart], b[apart]
    # Heights of each face's corners over the other's plane, reduced per pair.
    ab_low, ab_high, a_corners = _heights(positions, first[a], count[a], facing[b], offsets[b])
    ba_low, ba_high, b_corners = _heights(positions, first[b], count[b], facing[a], offsets[a])
    crossing = (ab_low < -tiny) & (ab_high > tiny) & (ba_low < -tiny) & (ba_high > tiny)
    # Neighbours in a mesh meet (a corner in one place), they do not pass through each
    # other: a smooth surface's warped quads lie off each other's planes by their warp.
    # Vertices at one place are one (meshes that are not welded, faces of separate polygons).
    welded = unique_rows(np.round(vertices / tiny).astype(np.int64))[1]
    crossing &= ~_share_a_vertex(welded[scene.corner_vertices], a_corners, b_corners, count[a], count[b])
    # A shallow part on one side (sunk, or poking out) of a face that goes on past
    # ``depth`` on the other (smaller faces are within one patch anyway).
    shallow_a = (np.minimum(-ab_low, ab_high) <= depth) & (np.maximum(-ab_low, ab_high) >= depth)
    shallow_b = (np.minimum(-ba_low, ba_high) <= depth) & (np.maximum(-ba_low, ba_high) >= depth)
    receiver = np.concatenate([a[crossing & shallow_a], b[crossing & shallow_b]])
    through = np.concatenate([b[crossing & shallow_a], a[crossing & shallow_b]])
    found: dict[int, list[tuple]] = {}
    for r, t in sorted(zip(receiver.tolist(), through.tolist())):
        found.setdefault(int(usable[r]), []).append((facing[t], offsets[t], lows[t], highs[t]))
    return found


def _heights(positions, first, count, normal, offset):
    """Per pair: the lowest and highest of a face's corners over a plane (normal·x = offset),
    and the corner indices, laid end to end (pairs × their counts)."""
    starts, place = face_pairs.segments_of(count)
    owner = np.repeat(np.arange(len(first)), count)
    corners = first[owner] + place
    height = np.einsum("kd,kd->k", positions[corners], normal[owner]) - offset[owner]
    if len(height) == 0:
        return np.zeros(0), np.zeros(0), corners
    return np.minimum.reduceat(height, starts), np.maximum.reduceat(height, starts), corners


def _share_a_vertex(welded, a_corners, b_corners, a_count, b_count) -> np.ndarray:
    """Per pair, whether the two faces have a (welded) vertex in common."""
    pairs = len(a_count)
    if pairs == 0:
        return np.zeros(0, bool)
    vertices = int(welded.max()) + 1
    a_keys = np.unique(np.repeat(np.arange(pairs), a_count) * vertices + welded[a_corners])
    b_keys = np.unique(np.repeat(np.arange(pairs), b_count) * vertices + welded[b_corners])
    shared = np.zeros(pairs, bool)
    shared[np.intersect1d(a_keys, b_keys, assume_unique=True) // vertices] = True
    return shared


def _ticks(progress, total: int):
    """tick(done) calling progress("patches", done, total) at most every REPORT_SECONDS,
    and always for the last one (last=True)."""
    if progress is None:
        return lambda done, last=False: None
    shown = [-np.inf]

    def tick(done: int, last: bool = False) -> None:
        now = time.perf_counter()
        if last or now - shown[0] >= REPORT_SECONDS:
            progress("patches", done, max(total, 1))
            shown[0] = now

    return tick


def _covers(checked: CheckedScene, gap: float, emitter_gap: float, progress=None) -> dict[int, list[np.ndarray]]:
    """For each face that something rests on or hangs off: the outlines, (m, 3) each, of
    the faces within ``gap`` in front of it (or behind a two-sided one), nearly parallel,
    or within ``emitter_gap`` where either of the two emits; ``progress`` hears how many
    faces were searched."""
    scene, normals = checked.scene, checked.normals
    usable = np.flatnonzero(checked.usable)
    starts, vertices = scene.face_starts, scene.vertices
    if len(usable) < 2:
        return {}
    positions = vertices[scene.corner_vertices]
    lows = np.minimum.reduceat(positions, starts[usable], axis=0)
    highs = np.maximum.reduceat(positions, starts[usable], axis=0)
    # Nearly parallel planes share a key: the normal with its sign made canonical, rounded.
    sign = np.sign(normals[usable, np.abs(normals[usable]).argmax(axis=1)])
    canonical = normals[usable] * sign[:, None]
    offset = np.einsum("fd,fd->f", canonical, positions[starts[usable]])
    _, key = unique_rows(np.round(canonical / 0.02).astype(np.int64))
    tiny = 1e-6 * max(float(np.ptp(vertices, axis=0).max()), 1e-9)
    reach = np.where(scene.emission[usable].max(axis=1) > 0, max(gap, emitter_gap), gap)
    i, j = face_pairs.near_pairs(lows, highs, float(reach.max()) + tiny, key, _searched(progress))
    # The same way round: strictly off the plane (a coplanar face is a neighbour); the
    # other way round: touching counts (a box's bottom on the floor).
    apart, pair = np.abs(offset[i] - offset[j]), np.maximum(reach[i], reach[j])
    keep = ((sign[i] != sign[j]) | (apart >= tiny)) & (apart <= pair + tiny)
    keep &= np.all((lows[j] <= highs[i] + pair[:, None]) & (highs[j] >= lows[i] - pair[:, None]), axis=1)
    i, j, pair = i[keep], j[keep], pair[keep]
    # Each pair both ways round: either face may be the one the other rests on.
    receiver, cover = usable[np.concatenate([i, j])], usable[np.concatenate([j, i])]
    within = np.concatenate([pair, pair])
    order = np.lexsort((cover, receiver))
    receiver, cover, within = receiver[order], cover[order], within[order]
    chosen = _contacting(scene, normals, receiver, cover, within, tiny)
    convex = convex_faces(vertices, starts, scene.corner_vertices, normals)
    found: dict[int, list[np.ndarray]] = {}
    for r, c in zip(receiver[chosen].tolist(), cover[chosen].tolist()):
        outline = positions[starts[c]:starts[c + 1]]
        if len(outline) > 3 and not convex[c]:
            triangles, _ = triangulate(outline, np.array([0, len(outline)]), np.arange(len(outline)),
                                       normals[c][None])
            found.setdefault(r, []).extend(outline[t] for t in triangles)
        else:
            found.setdefault(r, []).append(outline)
    return found


def _contacting(scene, normals, receiver, cover, gap, tiny) -> np.ndarray:
    """Where ``cover`` (a face per pair) lies within ``gap`` on a side of ``receiver`` that
    is a surface, nearly parallel, and is not merely a coplanar neighbour, (p,) bool."""
    if len(receiver) == 0:
        return np.zeros(0, bool)
    starts, positions = scene.face_starts, scene.vertices[scene.corner_vertices]
    facing = np.einsum("pd,pd->p", normals[receiver], normals[cover])
    counts = np.diff(starts)[cover]
    first, place = face_pairs.segments_of(counts)
    owner = np.repeat(np.arange(len(cover)), counts)
    base = positions[starts[receiver]]
    height = np.einsum("kd,kd->k", positions[starts[cover][owner] + place] - base[owner], normals[receiver][owner])
    low, high = np.minimum.reduceat(height, first), np.maximum.reduceat(height, first)
    distance = np.add.reduceat(height, first) / counts
    front = (-tiny <= distance) & (distance <= gap + tiny)
    back = scene.two_sided[receiver] & (-gap - tiny <= distance) & (distance <= tiny)
    neighbour = (np.abs(distance) <= tiny) & (facing > 0)     # the same plane, the same way
    return (np.abs(facing) >= PARALLEL) & (high - low <= gap) & (front | back) & ~neighbour


def _pieces_of(face: np.ndarray, face_count: int):
    """pieces_of(f): the indices of the pieces of scene face f, in order (one sort for all)."""
    by_face = np.argsort(face, kind="stable")
    first = np.searchsorted(face[by_face], np.arange(face_count + 1))
    return lambda f: by_face[first[f]:first[f + 1]]


def _searched(progress):
    """searched(done, total), a face_pairs search's progress, as progress("patches", …)
    at most every REPORT_SECONDS (and at the end)."""
    if progress is None:
        return None
    ticks = []

    def searched(done: int, total: int) -> None:
        if not ticks:
            ticks.append(_ticks(progress, total))
        ticks[0](done, last=done >= total)

    return searched


def _plane_frame(normal: np.ndarray) -> np.ndarray:
    """Two unit axes (2, 3) of the plane with ``normal``, right-handed about it."""
    x, y, z = (float(c) for c in normal)
    # u = helper × normal, the helper x (or y where the normal is near x); v = normal × u.
    u = (0.0, -z, y) if abs(x) < 0.9 else (z, 0.0, -x)
    length = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]) ** 0.5
    u = (u[0] / length, u[1] / length, u[2] / length)
    v = (y * u[2] - z * u[1], z * u[0] - x * u[2], x * u[1] - y * u[0])
    return np.array([u, v])


def _cut(polygon: np.ndarray, packed: tuple[np.ndarray, np.ndarray], frame: np.ndarray) -> list[np.ndarray]:
    """A convex polygon (m, d) cut by the ``_packed`` outlines (as seen along the plane's
    normal) into convex parts; [polygon] when no outline crosses it (compiled:
    core/clipping.py)."""
    return list(clipping.cut(np.ascontiguousarray(polygon, np.float64), *packed,
                             np.ascontiguousarray(frame, np.float64), SLIVER))


def _under(polygon: np.ndarray, packed: tuple[np.ndarray, np.ndarray], frame: np.ndarray) -> bool:
    """Whether a part (wholly inside or outside each outline) lies under one: its centroid."""
    return bool(clipping.under(np.ascontiguousarray(polygon, np.float64), *packed,
                               np.ascontiguousarray(frame, np.float64)))


def _packed(outlines: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Outlines as the compiled code takes them: all corners (t, 2), and where each starts."""
    return (np.concatenate(outlines).astype(np.float64),
            np.cumsum([0] + [len(flat) for flat in outlines]).astype(np.int64))


def _counter_clockwise(flat: np.ndarray) -> np.ndarray:
    return flat[::-1] if _signed_area(flat) < 0 else flat


def _clip(polygon, frame, direction, limit):
    """The part of a convex polygon (m, d) where direction·(position in the plane) ≥ limit
    (Sutherland–Hodgman against one line), attributes interpolated along the edges
    (compiled: core/clipping.py)."""
    return clipping.clip(np.ascontiguousarray(polygon, np.float64), np.ascontiguousarray(frame, np.float64),
                         float(direction[0]), float(direction[1]), float(limit))


def _as_patches(polygon: np.ndarray, frame: np.ndarray, least: float) -> list[np.ndarray]:
    """A convex polygon as one triangle or quad, or as a fan of triangles; corners that
    repeat dropped first, and fan triangles of no area (collinear corners) left out."""
    frame = np.ascontiguousarray(frame, np.float64)
    polygon = polygon[clipping.distinct(np.ascontiguousarray(polygon, np.float64), frame)]
    if len(polygon) == 4 or len(polygon) == 3:
        return [polygon]
    fan = [polygon[[0, k, k + 1]] for k in range(1, len(polygon) - 1)]
    return [t for t in fan if clipping.plane_area(t, frame) > least]


def _signed_area(flat: np.ndarray) -> float:
    # The shoelace with the wrap-around term apart: np.roll costs more than the sum on a
    # polygon of a few corners, and this runs for every part of every cut piece.
    x, y = flat[:, 0], flat[:, 1]
    return 0.5 * float(x[:-1] @ y[1:] - y[:-1] @ x[1:] + x[-1] * y[0] - y[-1] * x[0])


def _area(flat: np.ndarray) -> float:
    return abs(_signed_area(flat))
