"""Ray casting through Embree: the one place where arrays become float32 for embreex."""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
from embreex import mesh_construction, rtcore_scene

# Rays are cast in bounded batches so a block of form factors never holds more than
# a few hundred megabytes of ray data at once.
BATCH = 1 << 20


@dataclass
class Hits:
    """Closest hits of a batch of rays.

    Attributes
    ----------
    triangle : (k,) int64, index of the hit triangle, -1 where the ray escaped
    distance : (k,) float64
    u, v : (k,) float64, barycentrics: point = (1-u-v)·p0 + u·p1 + v·p2
    """

    triangle: np.ndarray
    distance: np.ndarray
    u: np.ndarray
    v: np.ndarray


class Tracer:
    """An Embree scene over triangles, built once and queried many times.

    Parameters
    ----------
    triangles : (t, 3, 3) float64, world positions
    """

    def __init__(self, triangles: np.ndarray):
        triangles = np.asarray(triangles)
        if triangles.ndim != 3 or triangles.shape[1:] != (3, 3):
            raise ValueError(f"triangles must be (t, 3, 3), got {triangles.shape}")
        self._scene = rtcore_scene.EmbreeScene(robust=True)  # watertight edges: no rays lost through cracks
        self._empty = len(triangles) == 0
        if not self._empty:
            mesh_construction.TriangleMesh(self._scene, np.ascontiguousarray(triangles, np.float32))
        extent = float(np.ptp(triangles.reshape(-1, 3), axis=0).max()) if len(triangles) else 1.0
        # float32 geometry is only exact to ~1e-7 of the scene's size: callers lift ray
        # ends this far off their surfaces, along the normal, so a ray neither hits the
        # patch it leaves or reaches nor slips past a neighbouring wall.
        self.epsilon = 2e-5 * max(extent, 1e-6)
        self._counts = threading.local()
        self._total = 0
        self._adding = threading.Lock()

    @property
    def rays_cast(self) -> int:
        """Rays this thread has cast through the scene: threads of one worker share a
        tracer, and a job counts its own rays as the difference."""
        return getattr(self._counts, "rays", 0)

    @property
    def all_rays(self) -> int:
        """Rays every thread has cast through the scene (a stage run on threads counts here)."""
        return self._total

    def _count(self, rays: int) -> None:
        self._counts.rays = self.rays_cast + rays
        with self._adding:
            self._total += rays

    def occluded(self, origins: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """Whether anything blocks each segment between two points (lifted off surfaces).

        Parameters
        ----------
        origins, targets : (k, 3) float64

        Returns
        -------
        (k,) bool
        """
        direction = targets - origins
        length = np.linalg.norm(direction, axis=1)
        direction = direction / np.where(length > 0, length, 1)[:, None]
        blocked = np.zeros(len(origins), bool)
        if self._empty:
            return blocked
        for lo in range(0, len(origins), BATCH):
            sl = slice(lo, lo + BATCH)
            live = np.flatnonzero(length[sl] > 0) + lo
            if len(live) == 0:
                continue
            result = self._scene.run(_f32(origins[live]), _f32(direction[live]),
                                     dists=_f32(length[live]), query="OCCLUDED")
            blocked[live] = result >= 0
            self._count(len(live))
        return blocked

    def occluded_towards(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """Whether rays from points along unit directions hit anything at all, (k,) bool."""
        blocked = np.zeros(len(origins), bool)
        if self._empty:
            return blocked
        for lo in range(0, len(origins), BATCH):
            sl = slice(lo, lo + BATCH)
            blocked[sl] = self._scene.run(_f32(origins[sl]), _f32(directions[sl]), query="OCCLUDED") >= 0
            self._count(len(blocked[sl]))
        return blocked

    def first_hits(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """The triangle each ray with a unit direction hits first, (k,) int32, -1 for none.

        Asks Embree for the primitive alone, which is what form factors and the gather need,
        and hands back its own array (a copy to int64 cost a tenth of the tally).
        """
        if self._empty or len(origins) == 0:
            return np.full(len(origins), -1, np.int32)
        parts = []
        for lo in range(0, len(origins), BATCH):
            sl = slice(lo, lo + BATCH)
            parts.append(self._scene.run(_f32(origins[sl]), _f32(directions[sl])))
            self._count(len(parts[-1]))
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    def intersect(self, origins: np.ndarray, directions: np.ndarray,
                  skip: float | np.ndarray = 0.0) -> Hits:
        """Closest hits of rays with unit ``directions``, ignoring the first ``skip`` metres.

        ``skip`` is one distance or (k,) of them (a camera's near clip, say).
        """
        k = len(origins)
        skip = np.broadcast_to(np.asarray(skip, np.float64).reshape(-1), (k,))
        hits = Hits(np.full(k, -1, np.int64), np.full(k, np.inf), np.zeros(k), np.zeros(k))
        if self._empty:
            return hits
        start = origins + directions * skip[:, None]
        for lo in range(0, k, BATCH):
            sl = slice(lo, lo + BATCH)
            out = self._scene.run(_f32(start[sl]), _f32(directions[sl]), output=1)
            prim = out["primID"].astype(np.int64)
            hit = prim >= 0
            hits.triangle[sl] = prim
            hits.distance[sl] = np.where(hit, out["tfar"].astype(np.float64) + skip[sl], np.inf)
            hits.u[sl] = out["u"]
            hits.v[sl] = out["v"]
            self._count(len(prim))
        return hits


def _f32(array: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(array, dtype=np.float32)
