"""Principled BSDF as radiosity sees it: a diffuse base under dielectric specular layers.

Cycles (4.x, 5.x) lays a GGX dielectric specular layer over the diffuse base and weights
the base by what the layer does not reflect: the diffuse lobe seen from direction ω_o has
weight 1 − E(μ_o), E the layer's directional albedo (measured: a white base under a
uniform world sums to 0.993–0.9996, and a black one shows E within 1–3 % of the
single-scattering albedo computed here, docs/materials.md). For radiosity that gives

- the colour shown (a pixel, or a baked corner seen along its normal): the diffuse
  part alone, base · w · (1 − E(μ)), as Cycles' diffuse passes show;
- the light sent back into the room: the diffuse part over all directions,
  base · w · (1 − Ē), plus what the layers reflect, w · Ē and a metal's colour (the
  light the specular layer reflects is not lost to the room). Of the lamps' light that
  share is traced where the lobes send it (core/glossy.py); the rest is spread as if
  diffuse.

Ē is E's cosine-weighted mean over the hemisphere. An optional clear coat is one more
layer over everything.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

# Directions at which each layer's albedo is tabulated (μ = cos θ), and the stratified
# visible normals averaged at each (64² per μ: the table is exact to ~1e-4).
MU = np.linspace(0.0, 1.0, 33)
NORMALS_PER_AXIS = 64


@dataclass(frozen=True)
class Layer:
    """What a material lays over its base colour (one per material, like a texture).

    Attributes
    ----------
    diffuse : share of the base that is diffuse: (1 − metallic)(1 − transmission)
    roughness, eta : the specular layer's Roughness and effective IOR (eta 1: none)
    metal : (3,) albedo of the metallic lobe (metallic × base colour): sent back into
        the room, never shown
    coat, coat_roughness, coat_eta : weight, roughness and IOR of a clear coat
    """

    diffuse: float = 1.0
    roughness: float = 0.5
    eta: float = 1.5
    metal: tuple = (0.0, 0.0, 0.0)
    coat: float = 0.0
    coat_roughness: float = 0.03
    coat_eta: float = 1.5

    @property
    def plain(self) -> bool:
        """Whether it lays nothing over the base (a Lambert surface)."""
        return (self.diffuse == 1.0 and self.eta == 1.0 and self.coat == 0.0
                and not any(self.metal))

    def shown(self, mu) -> np.ndarray:
        """Factor on the base colour of the diffuse light leaving towards μ, (k,)."""
        mu = np.asarray(mu, float)
        return (self.diffuse * (1.0 - albedo(self.roughness, self.eta, mu))
                * (1.0 - self.coat * albedo(self.coat_roughness, self.coat_eta, mu)))

    def transport(self, base: np.ndarray, specular: np.ndarray | None = None) -> np.ndarray:
        """Reflectance for the radiosity system from base colours (k, 3): everything that
        leaves the surface again, diffuse and specular, (k, 3).

        ``specular`` (k,) is the specular layer's albedo for the light at hand, Ē by
        default (light from everywhere); light from one direction is reflected E(μ_in).
        """
        under = average(self.roughness, self.eta)
        specular = under if specular is None else np.asarray(specular)[:, None]
        inner = self.diffuse * (base * (1.0 - under) + specular) + np.asarray(self.metal)[None, :]
        coat = self.coat * average(self.coat_roughness, self.coat_eta)
        return np.clip(inner * (1.0 - coat) + coat, 0.0, 1.0)


def direct_transport(layer: Layer, base: np.ndarray, weights: np.ndarray, cosines: np.ndarray) -> np.ndarray:
    """``transport`` for direct light arriving from lights with shares ``weights`` at
    ``cosines`` (k, l) each (``lighting.incidence``; NaN: from everywhere), (k, 3)."""
    under = average(layer.roughness, layer.eta)
    reflected = np.where(np.isnan(cosines), under, albedo(layer.roughness, layer.eta, np.nan_to_num(cosines)))
    total = weights.sum(axis=1)
    specular = np.where(total > 0, (weights * reflected).sum(axis=1) / np.where(total > 0, total, 1), under)
    return layer.transport(base, specular)


def effective_eta(ior: float, level: float) -> float:
    """The IOR whose normal-incidence reflectance is F0(ior) · 2 · Specular IOR Level, as
    Cycles' Principled BSDF scales it (0.5 leaves the IOR as it is, 0 removes reflection)."""
    f0 = min(((ior - 1.0) / (ior + 1.0)) ** 2 * 2.0 * max(level, 0.0), 0.9999)
    root = np.sqrt(f0)
    return float((1.0 + root) / (1.0 - root))


def albedo(roughness: float, eta: float, mu) -> np.ndarray:
    """Directional albedo E(μ) of a GGX dielectric layer, interpolated from its table."""
    if eta == 1.0:
        return np.zeros(np.shape(mu))
    return np.interp(mu, MU, _table(round(float(roughness), 6), round(float(eta), 6)))


def average(roughness: float, eta: float) -> float:
    """Ē = 2 ∫ E(μ) μ dμ: the layer's albedo under uniform light."""
    if eta == 1.0:
        return 0.0
    table = _table(round(float(roughness), 6), round(float(eta), 6))
    weighted = 2.0 * MU * table
    return float(((weighted[1:] + weighted[:-1]) / 2 * np.diff(MU)).sum())   # the trapezoid rule


@lru_cache(maxsize=256)
def _table(roughness: float, eta: float) -> np.ndarray:
    """E at each μ of MU: single scattering from GGX (α = roughness², Smith height-correlated
    shadowing) with the exact Fresnel of a dielectric, averaged over stratified visible
    normals (Heitz 2018): E(μ) = mean of F(ω_o·h) · G2 / G1(ω_o)."""
    alpha = max(roughness * roughness, 1e-4)
    n = NORMALS_PER_AXIS
    u1, u2 = ((np.indices((n, n)).reshape(2, -1) + 0.5) / n)
    table = np.zeros(len(MU))
    for index, mu in enumerate(MU):
        mu = max(mu, 1e-4)
        view = np.array([np.sqrt(1.0 - mu * mu), 0.0, mu])
        half = _visible_normals(view, alpha, u1, u2)
        cosine = half @ view
        light = 2.0 * cosine[:, None] * half - view
        up = light[:, 2] > 0
        lam_v, lam_l = smith_lambda(mu, alpha), smith_lambda(np.maximum(light[:, 2], 1e-9), alpha)
        weight = np.where(up, (1.0 + lam_v) / (1.0 + lam_v + lam_l), 0.0)
        table[index] = float((fresnel(cosine, eta) * weight).mean())
    table[0] = table[1] + (table[1] - table[2])          # μ = 0 by extrapolation
    return np.clip(table, 0.0, 1.0)


def _visible_normals(view, alpha, u1, u2):
    """Microfacet normals distributed as GGX's visible normals from one ``view`` (3,)."""
    count = len(u1)
    return visible_normals(np.broadcast_to(view, (count, 3)), np.full(count, alpha), u1, u2)


def visible_normals(views: np.ndarray, alphas: np.ndarray, u1: np.ndarray, u2: np.ndarray) -> np.ndarray:
    """Microfacet normals distributed as GGX's visible normals (Heitz 2018), (k, 3), in
    frames whose z is the surface normal: one per view (k, 3) (unit, z > 0), roughness
    α (k,) and pair of uniform numbers u1, u2 (k,)."""
    alphas = np.asarray(alphas, float)
    stretched = np.stack([alphas * views[:, 0], alphas * views[:, 1], views[:, 2]], axis=1)
    stretched /= np.linalg.norm(stretched, axis=1, keepdims=True)
    t1 = np.cross([0.0, 0.0, 1.0], stretched)
    length = np.linalg.norm(t1, axis=1, keepdims=True)
    t1 = np.where(length > 1e-6, t1 / np.maximum(length, 1e-300), [[1.0, 0.0, 0.0]])
    t2 = np.cross(stretched, t1)
    radius = np.sqrt(u1)
    phi = 2.0 * np.pi * u2
    p1, p2 = radius * np.cos(phi), radius * np.sin(phi)
    s = 0.5 * (1.0 + stretched[:, 2])
    p2 = (1.0 - s) * np.sqrt(1.0 - p1 * p1) + s * p2
    p3 = np.sqrt(np.maximum(0.0, 1.0 - p1 * p1 - p2 * p2))
    normal = p1[:, None] * t1 + p2[:, None] * t2 + p3[:, None] * stretched
    normal = np.stack([alphas * normal[:, 0], alphas * normal[:, 1], np.maximum(normal[:, 2], 1e-9)], axis=1)
    return normal / np.linalg.norm(normal, axis=1, keepdims=True)


def smith_lambda(cosine, alpha):
    """Smith's Λ of GGX for a direction at ``cosine`` to the normal."""
    tangent2 = (1.0 - cosine * cosine) / (cosine * cosine)
    return 0.5 * (np.sqrt(1.0 + alpha * alpha * tangent2) - 1.0)


def fresnel(cosine, eta):
    """Unpolarised Fresnel reflectance of a dielectric of relative IOR ``eta`` (> 1)."""
    c = np.abs(cosine)
    g2 = eta * eta - 1.0 + c * c
    g = np.sqrt(np.maximum(g2, 0.0))
    a = (g - c) / (g + c)
    b = (c * (g + c) - 1.0) / (c * (g - c) + 1.0)
    return np.where(g2 > 0, 0.5 * a * a * (1.0 + b * b), 1.0)
