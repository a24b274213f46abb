"""Analytic primitives of the procedural scene: exact ray intersection, texture, mesh.

# Shapes: M rays.

Rays are ``x(t) = o + t d`` with ``d`` not normalised; every intersection returns the
ray parameter ``t`` of the first surface point with ``t > 0`` (``inf`` on a miss) and
the outward unit normal there. With the camera rays of ``rays.camera_rays`` (camera-frame
z component -1), ``t`` is the z-depth. All arithmetic is float64.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

_EPS = 1e-9


@dataclass(frozen=True)
class Primitive:
    """One coloured solid of the procedural scene.

    Attributes:
        kind: "sphere", "box" (axis-aligned) or "cylinder" (axis along world z, capped).
        center: world position of the centre.
        size: sphere (radius,); box (half-extent x, y, z); cylinder (radius, half-height).
        colors: two RGB albedos in [0, 1] that the pattern alternates between.
        pattern: "checker" (3-D cells), "stripes" (bands along z) or "sectors"
            (alternating wedges around the z axis, so each side looks different).
        frequency: cells per scene unit for checker and stripes; wedges for sectors.
    """

    kind: str
    center: tuple[float, float, float]
    size: tuple[float, ...]
    colors: tuple[tuple[float, float, float], tuple[float, float, float]]
    pattern: str
    frequency: float

    def bounds(self) -> np.ndarray:
        """Axis-aligned bounds [[xmin, ymin, zmin], [xmax, ymax, zmax]]."""
        c = np.asarray(self.center, dtype=np.float64)
        if self.kind == "sphere":
            half = np.full(3, self.size[0])
        elif self.kind == "box":
            half = np.asarray(self.size, dtype=np.float64)
        else:
            half = np.array([self.size[0], self.size[0], self.size[1]])
        return np.stack([c - half, c + half])


def intersect_sphere(o: np.ndarray, d: np.ndarray, prim: Primitive) -> tuple[np.ndarray, ...]:
    """``|o + t d − c|² = r²``: ``t = (−b − √(b² − 4ac)) / 2a``, the smaller positive root.

    With ``a = d·d``, ``b = 2 d·(o − c)``, ``c' = |o − c|² − r²``; the larger root is used
    only when the origin is inside the sphere.
    """
    q = o - np.asarray(prim.center)
    a = np.sum(d * d, -1)
    b = 2.0 * np.sum(d * q, -1)
    c = np.sum(q * q, -1) - prim.size[0] ** 2
    disc = b * b - 4.0 * a * c
    root = np.sqrt(np.maximum(disc, 0.0))
    t0, t1 = (-b - root) / (2.0 * a), (-b + root) / (2.0 * a)
    t = np.where(t0 > _EPS, t0, t1)
    t = np.where((disc >= 0.0) & (t > _EPS), t, np.inf)
    hit_t = np.where(np.isfinite(t), t, 0.0)  # a miss's normal is never used: keep it finite
    normal = (q + hit_t[:, None] * d) / prim.size[0]
    return t, normal


def intersect_box(o: np.ndarray, d: np.ndarray, prim: Primitive) -> tuple[np.ndarray, ...]:
    """Slab test: ``t_near = max_k min(t_k⁻, t_k⁺)``, ``t_far = min_k max(t_k⁻, t_k⁺)``.

    ``t_k^± = (c_k ± h_k − o_k) / d_k``; a hit needs ``t_near ≤ t_far`` and ``t_far > 0``.
    The normal is ``±e_k`` for the axis k that attains ``t_near``.
    """
    lo, hi = prim.bounds()
    safe = np.where(np.abs(d) < _EPS, np.where(d < 0, -_EPS, _EPS), d)
    ta, tb = (lo - o) / safe, (hi - o) / safe
    tmin, tmax = np.minimum(ta, tb), np.maximum(ta, tb)
    t_near, t_far = tmin.max(-1), tmax.min(-1)
    inside = t_near <= _EPS
    t = np.where(inside, t_far, t_near)
    t = np.where((t_near <= t_far) & (t > _EPS), t, np.inf)
    axis = np.where(inside, tmax.argmin(-1), tmin.argmax(-1))
    normal = np.zeros_like(d)
    rows = np.arange(len(d))
    normal[rows, axis] = -np.sign(safe[rows, axis]) * np.where(inside, -1.0, 1.0)
    return t, normal


def intersect_cylinder(o: np.ndarray, d: np.ndarray, prim: Primitive) -> tuple[np.ndarray, ...]:
    """Capped cylinder ``(x − cx)² + (y − cy)² ≤ r²``, ``|z − cz| ≤ h``: nearest of side and caps.

    Side: the 2-D quadratic of ``intersect_sphere`` in x, y, kept where ``|z(t) − cz| ≤ h``.
    Caps: ``t = (cz ± h − o_z) / d_z``, kept where the point lies within radius r.
    """
    r, h = prim.size
    q = o - np.asarray(prim.center)
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2.0 * (d[:, 0] * q[:, 0] + d[:, 1] * q[:, 1])
    c = q[:, 0] ** 2 + q[:, 1] ** 2 - r * r
    disc = b * b - 4.0 * a * c
    root = np.sqrt(np.maximum(disc, 0.0))
    a_safe = np.maximum(a, _EPS)
    candidates = []
    for t_side in ((-b - root) / (2.0 * a_safe), (-b + root) / (2.0 * a_safe)):
        ok = (disc >= 0) & (a > _EPS) & (np.abs(q[:, 2] + t_side * d[:, 2]) <= h)
        candidates.append(np.where(ok & (t_side > _EPS), t_side, np.inf))
    dz = np.where(np.abs(d[:, 2]) < _EPS, _EPS, d[:, 2])
    for sign in (-1.0, 1.0):
        t_cap = (sign * h - q[:, 2]) / dz
        p = q[:, :2] + t_cap[:, None] * d[:, :2]
        ok = (np.sum(p * p, -1) <= r * r) & (t_cap > _EPS)
        candidates.append(np.where(ok, t_cap, np.inf))
    stack = np.stack(candidates, -1)
    which, t = stack.argmin(-1), stack.min(-1)
    p = q + np.where(np.isfinite(t), t, 0.0)[:, None] * d
    normal = np.zeros_like(d)
    normal[:, :2] = p[:, :2] / r
    cap = which >= 2
    normal[cap] = 0.0
    normal[cap, 2] = np.where(which[cap] == 2, -1.0, 1.0)
    return t, normal


INTERSECT = {"sphere": intersect_sphere, "box": intersect_box, "cylinder": intersect_cylinder}
PATTERNS = ("checker", "stripes", "sectors")


def albedo(points: np.ndarray, prim: Primitive) -> np.ndarray:
    """Surface colour at world points [M, 3]: ``colors[k]`` with pattern parity k ∈ {0, 1}.

    checker: ``k = (⌊f q_x⌋ + ⌊f q_y⌋ + ⌊f q_z⌋) mod 2``; stripes: ``k = ⌊f q_z⌋ mod 2``;
    sectors: ``k = ⌊f (atan2(q_y, q_x) + π) / 2π⌋ mod 2``, with ``q = x − center``.
    """
    q = points - np.asarray(prim.center)
    f = prim.frequency
    if prim.pattern == "checker":
        k = np.floor(f * q).sum(-1)
    elif prim.pattern == "stripes":
        k = np.floor(f * q[:, 2])
    else:
        k = np.floor(f * (np.arctan2(q[:, 1], q[:, 0]) + np.pi) / (2.0 * np.pi))
    parity = (k.astype(np.int64) % 2)[:, None]
    colors = np.asarray(prim.colors, dtype=np.float64)
    return np.where(parity == 0, colors[0], colors[1])


def shade(base: np.ndarray, normals: np.ndarray, light: np.ndarray, ambient: float) -> np.ndarray:
    """View-independent Lambert shading: ``c = albedo (ambient + (1 − ambient) max(0, n·l))``."""
    lambert = np.clip(normals @ light, 0.0, None)[:, None]
    return base * (ambient + (1.0 - ambient) * lambert)


def ray_cast(
    prims: list[Primitive],
    origins: np.ndarray,
    dirs: np.ndarray,
    light: tuple[float, float, float],
    ambient: float,
    background: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Colour [M, 3] and ray parameter t [M] of the nearest hit ``t* = min_p t_p`` of each ray.

    Hits are shaded with ``shade`` (``light`` normalised); misses get ``background`` and t = inf.
    """
    hits = [INTERSECT[p.kind](origins, dirs, p) for p in prims]
    t_all = np.stack([t for t, _ in hits])
    nearest, t = t_all.argmin(0), t_all.min(0)
    hit = np.isfinite(t)
    rgb = np.full_like(dirs, background)
    unit = np.asarray(light) / np.linalg.norm(light)
    for i, (prim, (_, normal)) in enumerate(zip(prims, hits, strict=True)):
        sel = hit & (nearest == i)
        points = origins[sel] + t[sel, None] * dirs[sel]
        rgb[sel] = shade(albedo(points, prim), normal[sel], unit, ambient)
    return rgb, t


def primitive_mesh(prim: Primitive) -> trimesh.Trimesh:
    """Triangle mesh of the primitive's surface with ``colors[0]`` as vertex colour."""
    if prim.kind == "sphere":
        mesh = trimesh.creation.uv_sphere(radius=prim.size[0], count=[33, 64])
    elif prim.kind == "box":
        mesh = trimesh.creation.box(extents=2.0 * np.asarray(prim.size))
    else:
        mesh = trimesh.creation.cylinder(
            radius=prim.size[0], height=2.0 * prim.size[1], sections=64
        )
    mesh.apply_translation(prim.center)
    rgba = np.append(np.round(255 * np.asarray(prim.colors[0])), 255).astype(np.uint8)
    mesh.visual.vertex_colors = np.tile(rgba, (len(mesh.vertices), 1))
    return mesh
