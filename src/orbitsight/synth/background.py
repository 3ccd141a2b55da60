"""The background: hull panels (geometry), stars and the Earth's limb (analytic, at infinity).

Stars and the Earth are directions in the world frame, so they show zero
disparity and stay fixed between views and frames; they have no depth.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from orbitsight.camera import project

if TYPE_CHECKING:
    import trimesh

HULL_MATERIALS = ("hull_white", "hull_grey", "hull_beige", "hull_backing", "grey_metal")
"""Materials of a hull mesh, indexed by its ``face_material``."""


@dataclass(frozen=True)
class HullMesh:
    """Hull panels in the world plane z = 0 (top faces at z = 0, normal +z)."""

    mesh: trimesh.Trimesh
    """Panels, seam backing and fasteners, world frame."""
    face_material: np.ndarray
    """(F,) int16 index into HULL_MATERIALS."""


_BOX_CORNERS = np.array([[i, j, k] for i in (-0.5, 0.5) for j in (-0.5, 0.5)
                         for k in (-0.5, 0.5)])
"""The unit cube's corners, in trimesh.creation.box's vertex order."""
_BOX_FACES = np.array([[1, 3, 0], [4, 1, 0], [0, 3, 2], [2, 4, 0], [1, 7, 3], [5, 1, 4],
                       [5, 7, 1], [3, 7, 2], [6, 4, 2], [2, 7, 6], [6, 5, 4], [7, 5, 6]])
"""Its 12 outward-wound triangles (trimesh.creation.box's)."""


def _boxes(sizes: np.ndarray, centers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (8 B, 3) and faces (12 B, 3) of B axis-aligned boxes (sizes, centres (B, 3)).

    The same boxes as trimesh.creation.box, built in one go: a hull has hundreds of
    fasteners, and one trimesh object each was most of a scene's set-up time.
    """
    sizes, centers = np.asarray(sizes, float), np.asarray(centers, float)
    v = _BOX_CORNERS[None] * sizes[:, None] + centers[:, None]
    f = _BOX_FACES[None] + 8 * np.arange(len(sizes))[:, None, None]
    return v.reshape(-1, 3), f.reshape(-1, 3)


def hull_panels(
    rng: np.random.Generator,
    extent: tuple[float, float] = (5.0, 5.0),
    panel: tuple[float, float] = (0.45, 0.9),
    seam: float = 0.008,
    thickness: float = 0.02,
) -> HullMesh:
    """A grid of panels with dark seams between them and fasteners along their edges.

    extent: (x, y) metres centred on the origin; panel: min/max panel side;
    seam: gap width in metres.  Seams are real gaps over a dark backing plate,
    fasteners small raised boxes, so both cast and catch shadows.
    """
    import trimesh  # only scene sampling builds meshes: render workers never need it

    ex, ey = extent
    sizes, centers, mats = [], [], []

    def cuts(length):
        c = [-length / 2]
        while c[-1] < length / 2 - panel[0]:
            c.append(c[-1] + rng.uniform(*panel))
        c[-1] = length / 2
        return np.array(c)

    xs = cuts(ex)
    for x0, x1 in zip(xs[:-1], xs[1:], strict=True):
        ys = cuts(ey)
        for y0, y1 in zip(ys[:-1], ys[1:], strict=True):
            sx, sy = x1 - x0 - seam, y1 - y0 - seam
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            sizes.append((sx, sy, thickness))
            centers.append((cx, cy, -thickness / 2))
            mats.append(int(rng.choice(3, p=(0.55, 0.3, 0.15))))
            # Fasteners: small raised heads along the panel rim.
            inset = 0.025
            nfx = max(2, int(sx / 0.15))
            nfy = max(2, int(sy / 0.15))
            pts = [(x, cy + s * (sy / 2 - inset)) for x in np.linspace(
                cx - sx / 2 + inset, cx + sx / 2 - inset, nfx) for s in (-1, 1)]
            pts += [(cx + s * (sx / 2 - inset), y) for y in np.linspace(
                cy - sy / 2 + inset, cy + sy / 2 - inset, nfy)[1:-1] for s in (-1, 1)]
            for px, py in pts:
                sizes.append((0.012, 0.012, 0.004))
                centers.append((px, py, 0.002))
                mats.append(4)
    sizes.append((ex, ey, 0.01))
    centers.append((0.0, 0.0, -thickness - 0.005))
    mats.append(3)
    vertices, faces = _boxes(sizes, centers)
    face_material = np.repeat(np.asarray(mats, np.int16), len(_BOX_FACES))
    return HullMesh(trimesh.Trimesh(vertices, faces, process=False), face_material)


@dataclass(frozen=True)
class Sky:
    """Stars and the Earth, all directions in the world frame."""

    star_dir_world: np.ndarray
    """(S, 3) float64 unit directions of the stars."""
    star_flux: np.ndarray
    """(S,) float32 linear brightness added to the star's pixel."""
    earth_dir_world: np.ndarray
    """(3,) unit direction towards the Earth's centre."""
    earth_visible: bool
    """Whether the Earth is drawn (Earth-shine is lit regardless)."""
    earth_angular_radius: float = np.radians(68.0)
    """Half-angle the Earth subtends in radians (about 68 deg at 450 km)."""


def random_stars(rng: np.random.Generator, n: int = 2500) -> tuple[np.ndarray, np.ndarray]:
    """Uniform directions with a steep power-law brightness: few bright stars, many faint."""
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    flux = (0.02 * rng.pareto(2.2, size=n) + 0.015).astype(np.float32)
    return d, np.minimum(flux, 1.5)


def draw_stars(
    img: np.ndarray, free: np.ndarray, sky: Sky, R_world_cam: np.ndarray, K, dist
) -> None:
    """Add star fluxes to (H, W, 3) linear ``img`` at pixels where ``free`` (H, W) is True."""
    h, w = free.shape
    d_cam = sky.star_dir_world @ R_world_cam  # rotation only: stars sit at infinity
    front = d_cam[:, 2] > 0.2
    uv = project(K, dist, d_cam[front])
    ui = np.rint(uv[:, 0]).astype(np.int64)
    vi = np.rint(uv[:, 1]).astype(np.int64)
    ok = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    ui, vi, f = ui[ok], vi[ok], sky.star_flux[front][ok]
    keep = free[vi, ui]
    np.add.at(img, (vi[keep], ui[keep]), f[keep, None] * np.array([0.95, 0.97, 1.0], np.float32))


def _fbm3(q: np.ndarray) -> np.ndarray:
    """Cheap smooth pseudo-noise on (N, 3) points: sum of warped sines, roughly in [-1, 1]."""
    out = np.zeros(len(q), np.float32)
    amp, freq = 0.5, 3.0
    # Contiguous columns: sines of strided (N, 3) columns run at half speed.
    x, y, z = (np.ascontiguousarray(q[:, i]) for i in range(3))
    for k in range(4):
        f = np.float32(freq)
        ax, ay, az = x * f, y * f, z * f
        out += amp * np.sin(ax + 1.7 * np.sin(ay * 1.3 + k)) * np.cos(
            az * 1.1 + 1.3 * np.sin(ax * 0.9 - k)
        )
        amp *= 0.55
        freq *= 2.1
    return out


def earth_radiance(
    rays_world: np.ndarray, sky: Sky, sun_dir_world: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Radiance (N, 3) and hit mask (N,) of the Earth and its thin atmosphere for unit rays.

    The Earth is a sphere of angular radius ``earth_angular_radius`` at
    infinity: only the ray direction matters, the camera position does not.
    """
    n = len(rays_world)
    out = np.zeros((n, 3), np.float32)
    if not sky.earth_visible or n == 0:
        return out, np.zeros(n, bool)
    c = sky.earth_dir_world
    r = np.sin(sky.earth_angular_radius)
    b = rays_world[:, 0] * c[0] + rays_world[:, 1] * c[1] + rays_world[:, 2] * c[2]
    disc = b * b - (1.0 - r * r)
    hit = (disc > 0) & (b > 0)
    # Atmosphere glow: a thin bluish band just above the limb.
    cosang = np.clip(b, -1, 1)
    limb = np.cos(sky.earth_angular_radius)
    above = (~hit) & (cosang > limb - 0.03) & (cosang <= limb + 1e-6)
    if np.any(above):
        g = ((cosang[above] - (limb - 0.03)) / 0.03) ** 3
        lit = np.clip(rays_world[above] @ sun_dir_world + 0.3, 0, 1)
        out[above] = (g * lit)[:, None] * np.array([0.10, 0.22, 0.55], np.float32)
    if not np.any(hit):
        return out, hit
    d = rays_world[hit]
    t = b[hit] - np.sqrt(disc[hit])
    nrm = (d * t[:, None] - c) / r
    q = nrm.astype(np.float32)
    cloud = np.clip(_fbm3(q * 2.0) * 1.6 + 0.1, 0, 1) ** 1.5
    land = _fbm3(q * 1.3 + 5.0) > 0.25
    base = np.where(
        land[:, None],
        np.array([0.10, 0.12, 0.06], np.float32),
        np.array([0.02, 0.07, 0.22], np.float32),
    )
    albedo = base * (1 - cloud[:, None]) + cloud[:, None] * np.float32(0.75)
    cos_sun = np.clip(nrm @ sun_dir_world, 0, 1).astype(np.float32)
    # Rim brightening: the atmosphere seen at grazing angles near the limb.
    mu = np.clip(-(nrm * d).sum(1), 0, 1).astype(np.float32)
    haze = np.square(np.square(1 - mu))
    rad = albedo * cos_sun[:, None] * (1 - 0.6 * haze[:, None])
    rad += (haze * np.clip(cos_sun + 0.2, 0, 1))[:, None] * np.array([0.12, 0.25, 0.6], np.float32)
    out[hit] = rad * np.float32(0.9)
    return out, hit
