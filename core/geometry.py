"""Patches together with their ray tracer: which patch, and which side of it, a ray hits."""

from __future__ import annotations

import threading

import numpy as np

from .patches import Patches
from .raycast import Hits, Tracer

_BUILDING = threading.Lock()  # threads of one worker share a geometry: one Embree scene


class PatchGeometry:
    """The patches of a bake and an Embree scene of their front triangles.

    The tracer is built lazily and never pickled, so a copy of this object sent to a
    worker process builds its own Embree scene once, on first use there.
    """

    def __init__(self, patches: Patches):
        self.patches = patches
        self._tracer: Tracer | None = None
        self.triangles, self.triangle_patch, self.triangle_slots = patches.front_triangles()
        # A warped quad (a subdivided curve) bulges off the two triangles Embree sees:
        # by ((c1 + c3) − (c0 + c2)) / 4 at its centre, along the normal.
        c = patches.corners
        bulge = np.einsum("pd,pd->p", (c[:, 1] + c[:, 3] - c[:, 0] - c[:, 2]) / 4, patches.normals)
        self.warp = np.where(patches.is_triangle, 0.0, np.abs(bulge))

    def recoloured(self, patches: Patches) -> PatchGeometry:
        """The same geometry with other patch materials (same corners): shares the Embree scene."""
        twin = object.__new__(PatchGeometry)
        twin.__dict__.update(self.__dict__)
        twin.patches = patches
        return twin

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_tracer"] = None
        return state

    def lift(self, patch: np.ndarray) -> np.ndarray:
        """How far off patch ``patch`` a ray must start to clear its own triangles, (k,)."""
        return self.tracer.epsilon + 2.0 * self.warp[patch]

    @property
    def tracer(self) -> Tracer:
        if self._tracer is None:
            with _BUILDING:
                if self._tracer is None:
                    self._tracer = Tracer(self.triangles)
        return self._tracer

    def hit_patches(self, directions: np.ndarray, hits: Hits | np.ndarray) -> np.ndarray:
        """The patch each ray lands on, (k,) int64, from its hits or just the triangles hit.

        A ray arriving against a front patch's normal lands on it; one arriving from
        behind lands on the back twin, or on nothing (-1) for a one-sided face, where
        the light is absorbed. Rays that escaped give -1 too.
        """
        triangle = hits.triangle if isinstance(hits, Hits) else hits
        hit = triangle >= 0
        front = np.where(hit, self.triangle_patch[np.maximum(triangle, 0)], -1)
        facing = np.einsum("kd,kd->k", directions, self.patches.normals[np.maximum(front, 0)]) < 0
        return np.where(hit, np.where(facing, front, self.patches.twin[np.maximum(front, 0)]), -1)

    def surface_points(self, hits: Hits) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For hits: the front patch, its three corner slots, and the barycentric weights.

        Returns
        -------
        patch : (k,) int64 (-1 for misses)
        slots : (k, 3) int64
        weights : (k, 3) float64
        """
        hit = hits.triangle >= 0
        tri = np.maximum(hits.triangle, 0)
        patch = np.where(hit, self.triangle_patch[tri], -1)
        weights = np.stack([1 - hits.u - hits.v, hits.u, hits.v], axis=1)
        return patch, self.triangle_slots[tri], weights
