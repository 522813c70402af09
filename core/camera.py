"""The pinhole and orthographic camera model, matching Blender's camera exactly."""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass, field

import numpy as np

from .errors import SceneError

PROJECTIONS = ("perspective", "orthographic")
SENSOR_FITS = ("AUTO", "HORIZONTAL", "VERTICAL")


@dataclass(frozen=True, eq=False)
class Camera:
    """A Blender camera: where it is, how it projects, and the image it makes.

    Raster coordinates are those of an image file: x to the right from the left
    edge, y *down* from the top edge, in pixels; pixel ``(i, j)`` (column ``i``,
    row ``j``, row 0 at the top) covers ``[i, i+1) x [j, j+1)`` and has its centre
    at ``(i + 0.5, j + 0.5)``.

    The projection follows Blender's ``BKE_camera_params_compute_viewplane``:
    the sensor (or ``ortho_scale``) spans the *fitted* image dimension, which is
    the width for ``HORIZONTAL``, the height for ``VERTICAL``, and for ``AUTO``
    whichever of ``resolution_x * pixel_aspect_x`` and
    ``resolution_y * pixel_aspect_y`` is larger (the width on a tie). ``AUTO``
    and ``HORIZONTAL`` use ``sensor_width_mm``; only ``VERTICAL`` uses
    ``sensor_height_mm``. ``shift_x`` and ``shift_y`` are both fractions of the
    fitted dimension.

    Parameters
    ----------
    matrix_world : (4, 4) float64
        Camera-to-world transform. The camera looks down its local -Z with +Y up
        and +X right. Scale is allowed and ignored: the rotation's columns are
        normalised, as Blender does for ``matrix_world.normalized()``.
    projection : {"perspective", "orthographic"}
    lens_mm, sensor_width_mm, sensor_height_mm : float
        Focal length and sensor size in millimetres (perspective only).
    sensor_fit : {"AUTO", "HORIZONTAL", "VERTICAL"}
    ortho_scale : float
        Extent in metres of the fitted dimension (orthographic only).
    shift_x, shift_y : float
        Lens shift in fractions of the fitted dimension.
    resolution_x, resolution_y : int
        Final image size in pixels (Blender's resolution times its percentage).
    pixel_aspect_x, pixel_aspect_y : float
        Pixel shape; only their ratio matters.
    clip_start, clip_end : float
        Visible depth range in metres along the view axis. Rays from
        :meth:`rays` start at the camera, not at the near plane; a renderer must
        ignore hits whose depth is outside ``[clip_start, clip_end]``
        (see :meth:`clip_distances`).
    """

    matrix_world: np.ndarray
    projection: str = "perspective"
    lens_mm: float = 50.0
    sensor_width_mm: float = 36.0
    sensor_height_mm: float = 24.0
    sensor_fit: str = "AUTO"
    ortho_scale: float = 6.0
    shift_x: float = 0.0
    shift_y: float = 0.0
    resolution_x: int = 1920
    resolution_y: int = 1080
    pixel_aspect_x: float = 1.0
    pixel_aspect_y: float = 1.0
    clip_start: float = 0.1
    clip_end: float = 1000.0
    # Derived in __post_init__; kept on the instance so rays() and project()
    # are a few vectorised lines each.
    _rotation: np.ndarray = field(init=False, repr=False)
    _inverse_rotation: np.ndarray = field(init=False, repr=False)
    _units: tuple[float, float, float, float] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        m, rotation, inverse = _checked_matrix(self.matrix_world)
        if self.projection not in PROJECTIONS:
            raise SceneError(f"camera projection {self.projection!r} is not one of {PROJECTIONS}")
        if self.sensor_fit not in SENSOR_FITS:
            raise SceneError(f"camera sensor_fit {self.sensor_fit!r} is not one of {SENSOR_FITS}")
        for name in ("lens_mm", "sensor_width_mm", "sensor_height_mm", "ortho_scale",
                     "pixel_aspect_x", "pixel_aspect_y"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise SceneError(f"camera {name} must be a positive finite number, got {value!r}")
        for name in ("resolution_x", "resolution_y"):
            value = getattr(self, name)
            try:
                as_int = operator.index(value)
            except TypeError:
                raise SceneError(f"camera {name} must be an integer number of pixels, got {value!r}") from None
            if as_int < 1:
                raise SceneError(f"camera {name} must be at least 1 pixel, got {as_int}")
            object.__setattr__(self, name, as_int)
        for name in ("shift_x", "shift_y"):
            if not math.isfinite(getattr(self, name)):
                raise SceneError(f"camera {name} must be finite, got {getattr(self, name)!r}")
        if not (math.isfinite(self.clip_start) and 0.0 < self.clip_start < self.clip_end):
            raise SceneError(
                "camera clip range must satisfy 0 < clip_start < clip_end, "
                f"got {self.clip_start!r}, {self.clip_end!r}"
            )

        # Blender measures the view plane in units of one pixel's width; a pixel is
        # ycor units tall, and the fitted dimension spans `viewfac` units.
        ycor = self.pixel_aspect_y / self.pixel_aspect_x
        width, height = self.resolution_x, self.resolution_y
        fit = self.fit
        viewfac = width if fit == "HORIZONTAL" else ycor * height
        if self.projection == "perspective":
            # BKE_camera_sensor_size: AUTO uses the width even when it fits the height.
            sensor = self.sensor_height_mm if self.sensor_fit == "VERTICAL" else self.sensor_width_mm
            extent = sensor / self.lens_mm  # view-plane extent at unit depth
        else:
            extent = self.ortho_scale
        scale = extent / viewfac
        object.__setattr__(self, "matrix_world", m)
        object.__setattr__(self, "_rotation", rotation)
        object.__setattr__(self, "_inverse_rotation", inverse)
        object.__setattr__(self, "_units", (scale, ycor, self.shift_x * viewfac, self.shift_y * viewfac))

    @classmethod
    def from_fov(
        cls,
        matrix_world: np.ndarray,
        fov_radians: float,
        resolution_x: int = 1920,
        resolution_y: int = 1080,
        *,
        sensor_fit: str = "AUTO",
        **kwargs,
    ) -> Camera:
        """A perspective camera whose fitted dimension spans ``fov_radians``.

        Uses Blender's ``fov = 2 atan(sensor / (2 lens))`` with the sensor size
        the fit uses: ``sensor_height_mm`` for ``VERTICAL``, else
        ``sensor_width_mm``. Other keyword arguments go to :class:`Camera`.
        """
        if not (math.isfinite(fov_radians) and 0.0 < fov_radians < math.pi):
            raise SceneError(f"camera field of view must be in (0, pi) radians, got {fov_radians!r}")
        sensor_key = "sensor_height_mm" if sensor_fit == "VERTICAL" else "sensor_width_mm"
        sensor = kwargs.get(sensor_key, cls.__dataclass_fields__[sensor_key].default)
        lens = sensor / (2.0 * math.tan(0.5 * fov_radians))
        return cls(
            matrix_world=matrix_world,
            projection="perspective",
            lens_mm=lens,
            sensor_fit=sensor_fit,
            resolution_x=resolution_x,
            resolution_y=resolution_y,
            **kwargs,
        )

    @property
    def fit(self) -> str:
        """The resolved fit, ``"HORIZONTAL"`` or ``"VERTICAL"`` (AUTO decided)."""
        if self.sensor_fit != "AUTO":
            return self.sensor_fit
        wide = self.resolution_x * self.pixel_aspect_x >= self.resolution_y * self.pixel_aspect_y
        return "HORIZONTAL" if wide else "VERTICAL"

    @property
    def position(self) -> np.ndarray:
        """Camera position in world space, (3,) float64."""
        return self.matrix_world[:3, 3].copy()

    @property
    def forward(self) -> np.ndarray:
        """Unit view direction (the camera's -Z) in world space, (3,) float64."""
        return -self._rotation[:, 2]

    def rays(self, pixel_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Primary rays through raster positions.

        Perspective rays start at the camera position; orthographic rays start
        on the camera's plane (depth 0) and all point along :attr:`forward`.
        Neither starts at the near plane: the renderer ignores hits closer than
        ``clip_start`` or farther than ``clip_end`` along the view axis, using
        :meth:`clip_distances` to turn those depths into ray distances.

        Parameters
        ----------
        pixel_xy : (k, 2) float64
            Raster positions, x right from the left edge, y down from the top.

        Returns
        -------
        origins : (k, 3) float64
        directions : (k, 3) float64
            Unit length.
        """
        xy = _as_points(pixel_xy, 2, "pixel_xy")
        scale, ycor, dx, dy = self._units
        u = (xy[:, 0] - 0.5 * self.resolution_x + dx) * scale
        v = ((0.5 * self.resolution_y - xy[:, 1]) * ycor + dy) * scale
        k = len(xy)
        if self.projection == "perspective":
            local = np.stack([u, v, -np.ones(k)], axis=1)
            origins = np.broadcast_to(self.matrix_world[:3, 3], (k, 3)).copy()
            directions = local @ self._rotation.T
        else:
            local = np.stack([u, v, np.zeros(k)], axis=1)
            origins = local @ self._rotation.T + self.matrix_world[:3, 3]
            directions = np.broadcast_to(self.forward, (k, 3)).copy()
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        return origins, directions

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points to raster positions and depths; the inverse of :meth:`rays`.

        Parameters
        ----------
        points : (k, 3) float64
            World-space positions.

        Returns
        -------
        pixel_xy : (k, 2) float64
            Raster positions, x right from the left edge, y down from the top.
            NaN for perspective points at depth 0.
        depth : (k,) float64
            Distance along the view axis, positive in front of the camera.
        """
        p = _as_points(points, 3, "points")
        local = (p - self.matrix_world[:3, 3]) @ self._inverse_rotation.T
        depth = -local[:, 2]
        if self.projection == "perspective":
            with np.errstate(divide="ignore", invalid="ignore"):
                safe = np.where(depth != 0.0, depth, np.nan)
                u, v = local[:, 0] / safe, local[:, 1] / safe
        else:
            u, v = local[:, 0], local[:, 1]
        scale, ycor, dx, dy = self._units
        x = u / scale + 0.5 * self.resolution_x - dx
        y = 0.5 * self.resolution_y - (v / scale - dy) / ycor
        return np.stack([x, y], axis=1), depth

    def clip_distances(self, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ray distances at which each ray crosses the near and far clip planes.

        Parameters
        ----------
        directions : (k, 3) float64
            Unit ray directions, as returned by :meth:`rays`.

        Returns
        -------
        t_near, t_far : (k,) float64
            Hits with ``t_near <= t <= t_far`` are inside the clip range.
        """
        d = _as_points(directions, 3, "directions")
        # Depth gained per unit of ray length, measured the way project() measures
        # depth, so the two agree even for a slightly sheared matrix_world.
        rate = -(d @ self._inverse_rotation[2])
        with np.errstate(divide="ignore"):
            return self.clip_start / rate, self.clip_end / rate

    def pixel_centres(self) -> np.ndarray:
        """Centres of all pixels, (h*w, 2) float64, row-major with the top row first."""
        return self.stratified_samples(0, 0, self.resolution_x, self.resolution_y, 1)

    def stratified_samples(
        self,
        x0: int,
        y0: int,
        x1: int,
        y1: int,
        aa: int,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """``aa x aa`` stratified raster samples per pixel of the tile ``[x0, x1) x [y0, y1)``.

        Each pixel is split into an ``aa x aa`` grid of strata and one sample is
        drawn uniformly in each; with ``rng=None`` every sample sits at its
        stratum's centre, which is deterministic.

        Returns
        -------
        (npix * aa * aa, 2) float64
            Pixels in row-major order (top row first); a pixel's ``aa * aa``
            samples are contiguous, themselves row-major.
        """
        aa = operator.index(aa)
        if aa < 1:
            raise SceneError(f"anti-aliasing samples per axis must be at least 1, got {aa}")
        if not (0 <= x0 < x1 <= self.resolution_x and 0 <= y0 < y1 <= self.resolution_y):
            raise SceneError(
                f"tile [{x0}, {x1}) x [{y0}, {y1}) is empty or outside the "
                f"{self.resolution_x} x {self.resolution_y} image; pass a tile inside it"
            )
        strata = np.arange(aa, dtype=np.float64)
        # Index order (row, column, sub-row, sub-column) gives the documented layout.
        rows = np.arange(y0, y1, dtype=np.float64)[:, None, None, None] + strata[None, None, :, None] / aa
        cols = np.arange(x0, x1, dtype=np.float64)[None, :, None, None] + strata[None, None, None, :] / aa
        shape = (y1 - y0, x1 - x0, aa, aa)
        if rng is None:
            jx = jy = np.full(shape, 0.5)
        else:
            jx, jy = rng.random(shape), rng.random(shape)
        xs = np.broadcast_to(cols, shape) + jx / aa
        ys = np.broadcast_to(rows, shape) + jy / aa
        return np.stack([xs.ravel(), ys.ravel()], axis=1)


def _as_points(values: np.ndarray, width: int, name: str) -> np.ndarray:
    array = np.asarray(values, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != width:
        raise SceneError(f"{name} must be (k, {width}), got {array.shape}")
    return array


def _checked_matrix(matrix_world: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read-only copies of the matrix, its column-normalised 3x3 part and that part's inverse."""
    m = np.array(matrix_world, dtype=np.float64)
    fix = "fix the camera object's transform"
    if m.shape != (4, 4):
        raise SceneError(f"camera matrix_world must be (4, 4), got {m.shape}; pass a 4x4 camera-to-world matrix")
    if not np.all(np.isfinite(m)):
        raise SceneError(f"camera matrix_world contains NaN or inf; {fix}")
    if not np.allclose(m[3], (0.0, 0.0, 0.0, 1.0)):
        raise SceneError(f"camera matrix_world last row must be (0, 0, 0, 1), got {m[3]}; pass an affine transform")
    lengths = np.linalg.norm(m[:3, :3], axis=0)
    if np.any(lengths < 1e-12):
        raise SceneError(f"camera matrix_world has a zero-length axis (scales {lengths}); give the camera a scale")
    # Blender's matrix_world.normalized() scales each column to unit length and
    # keeps any shear; project() then uses the true inverse, as world_to_camera_view does.
    rotation = m[:3, :3] / lengths
    if abs(np.linalg.det(rotation)) < 1e-9:
        raise SceneError(f"camera matrix_world is degenerate (its axes are coplanar); {fix}")
    inverse = np.linalg.inv(rotation)
    for array in (m, rotation, inverse):
        array.setflags(write=False)
    return m, rotation, inverse
