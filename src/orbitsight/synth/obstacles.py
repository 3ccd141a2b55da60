"""Obstacle objects: things in the workspace that are not catalog targets.

Each builder returns a mesh in its own object frame (roughly centred on the
origin) and the material names it may wear.  Pure functions of the generator.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.interpolate import CubicSpline

OBSTACLE_KINDS = ("cable", "tool", "bracket", "debris", "blanket")

ANY_COLOUR = (
    "white_paint", "light_grey_paint", "grey_paint", "dark_grey_paint", "beige_paint",
    "yellow_paint", "orange_paint", "red_paint", "green_paint", "blue_paint", "black_paint",
)


def tube(path: np.ndarray, radius: float, sides: int = 10) -> trimesh.Trimesh:
    """A capped tube swept along (N, 3) ``path`` with parallel-transported frames."""
    t = np.gradient(path, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    a = np.cross(t[0], [0.0, 0.0, 1.0] if abs(t[0, 2]) < 0.9 else [1.0, 0.0, 0.0])
    u = [a / np.linalg.norm(a)]
    for i in range(1, len(path)):
        v = u[-1] - np.dot(u[-1], t[i]) * t[i]
        u.append(v / np.linalg.norm(v))
    u = np.array(u)
    w = np.cross(t, u)
    ang = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = np.cos(ang)[None, :, None] * u[:, None] + np.sin(ang)[None, :, None] * w[:, None]
    verts = (path[:, None] + radius * ring).reshape(-1, 3)
    n = len(path)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(sides), indexing="ij")
    a0 = i * sides + j
    a1 = i * sides + (j + 1) % sides
    b0, b1 = a0 + sides, a1 + sides
    faces = np.concatenate([np.stack([a0, b0, b1], -1), np.stack([a0, b1, a1], -1)]).reshape(-1, 3)
    c0, c1 = len(verts), len(verts) + 1
    verts = np.vstack([verts, path[0], path[-1]])
    k = np.arange(sides)
    caps = np.concatenate([
        np.stack([np.full(sides, c0), (k + 1) % sides, k], -1),
        np.stack([np.full(sides, c1), (n - 1) * sides + k, (n - 1) * sides + (k + 1) % sides], -1),
    ])
    return trimesh.Trimesh(verts, np.vstack([faces, caps]), process=False)


def cable(rng: np.random.Generator) -> tuple[trimesh.Trimesh, tuple[str, ...]]:
    """A cable or hose: a thin tube along a smooth random bent path 0.3-1.2 m long."""
    n_ctrl = int(rng.integers(4, 7))
    length = rng.uniform(0.3, 1.2)
    step = length / (n_ctrl - 1)
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    pts = [np.zeros(3)]
    for _ in range(n_ctrl - 1):
        d = d + rng.normal(scale=0.6, size=3)
        d /= np.linalg.norm(d)
        pts.append(pts[-1] + step * d)
    pts = np.array(pts)
    s = CubicSpline(np.arange(n_ctrl), pts, bc_type="natural")
    path = s(np.linspace(0, n_ctrl - 1, 48))
    path -= path.mean(axis=0)
    r = rng.uniform(0.005, 0.02)
    mats = ("black_paint", "white_paint", "grey_paint", "orange_paint", "grey_metal")
    return tube(path, r, sides=10), (str(rng.choice(mats)),)


def _box(size, center) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=size)
    m.apply_translation(center)
    return m


def tool(rng: np.random.Generator) -> tuple[trimesh.Trimesh, tuple[str, ...]]:
    """A loose hand tool: a wrench (bar and head) or a driver (grip and shaft)."""
    if rng.random() < 0.5:
        ln = rng.uniform(0.15, 0.3)
        bar = _box((ln, 0.025, 0.008), (0, 0, 0))
        head = trimesh.creation.cylinder(radius=0.025, height=0.01, sections=16)
        head.apply_translation((ln / 2, 0, 0))
        parts = [bar, head]
    else:
        grip = trimesh.creation.cylinder(radius=0.016, height=0.11, sections=12)
        shaft = trimesh.creation.cylinder(radius=0.004, height=0.12, sections=8)
        shaft.apply_translation((0, 0, 0.115))
        parts = [grip, shaft]
    m = trimesh.util.concatenate(parts)
    m.apply_translation(-m.bounds.mean(axis=0))
    return m, (str(rng.choice(("bright_metal", "grey_metal", "red_paint", "yellow_paint"))),)


def bracket(rng: np.random.Generator) -> tuple[trimesh.Trimesh, tuple[str, ...]]:
    """An L or U bracket of flat plates, 5-20 cm."""
    a, b, w, t = rng.uniform(0.05, 0.2), rng.uniform(0.05, 0.15), rng.uniform(0.03, 0.1), 0.006
    parts = [_box((a, w, t), (a / 2, 0, t / 2)), _box((t, w, b), (t / 2, 0, b / 2))]
    if rng.random() < 0.4:
        parts.append(_box((t, w, b), (a - t / 2, 0, b / 2)))
    m = trimesh.util.concatenate(parts)
    m.apply_translation(-m.bounds.mean(axis=0))
    return m, (str(rng.choice(("grey_metal", "bright_metal", "white_paint", "dark_grey_paint"))),)


def debris(rng: np.random.Generator) -> tuple[trimesh.Trimesh, tuple[str, ...]]:
    """An irregular lumpy blob: a sphere with smooth random radial noise, 3-15 cm."""
    m = trimesh.creation.icosphere(subdivisions=2)
    v = m.vertices
    k = rng.normal(size=(6, 3)) * rng.uniform(1.0, 4.0, size=(6, 1))
    bump = np.sin(v @ k.T + rng.uniform(0, 2 * np.pi, 6)) @ rng.uniform(0.05, 0.2, 6)
    v = v * (1 + bump)[:, None] * rng.uniform(0.03, 0.15, size=3)
    mat = str(rng.choice(ANY_COLOUR + ("mli_gold",)))
    return trimesh.Trimesh(v, m.faces, process=False), (mat,)


def blanket(rng: np.random.Generator) -> tuple[trimesh.Trimesh, tuple[str, ...]]:
    """A loose wavy sheet (MLI or cloth), 0.25-0.8 m, rendered two-sided."""
    sx, sy = rng.uniform(0.25, 0.8, size=2)
    n = 24
    x, y = np.meshgrid(np.linspace(-sx / 2, sx / 2, n), np.linspace(-sy / 2, sy / 2, n))
    z = np.zeros_like(x)
    for _ in range(3):
        k = rng.normal(size=2) * rng.uniform(4, 14)
        z += rng.uniform(0.008, 0.03) * np.sin(k[0] * x + k[1] * y + rng.uniform(0, 6.3))
    z += rng.uniform(-0.3, 0.3) * x * x + rng.uniform(-0.3, 0.3) * y * y
    v = np.stack([x, y, z], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = i * n + j
    faces = np.concatenate(
        [np.stack([a, a + n, a + n + 1], -1), np.stack([a, a + n + 1, a + 1], -1)]
    )
    mats = ("mli_gold", "mli_silver", "white_paint", "beige_paint")
    return trimesh.Trimesh(v, faces.reshape(-1, 3), process=False), (str(rng.choice(mats)),)


BUILDERS = {"cable": cable, "tool": tool, "bracket": bracket, "debris": debris, "blanket": blanket}


def make_obstacle(kind: str, rng: np.random.Generator) -> tuple[trimesh.Trimesh, tuple[str, ...]]:
    """Build one obstacle of ``kind`` (one of OBSTACLE_KINDS)."""
    if kind not in BUILDERS:
        raise ValueError(f"unknown obstacle kind {kind!r}; expected one of {OBSTACLE_KINDS}")
    return BUILDERS[kind](rng)
