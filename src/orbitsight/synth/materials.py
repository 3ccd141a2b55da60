"""Orbital materials: a table of reflectance models and vectorised shading.

Every function works on the hit pixels of one material only (flat arrays), so
textures cost nothing where the material is not seen.  Radiance is linear and
relative: a white Lambert surface facing the sun returns about its albedo.
Procedural textures are functions of object-frame coordinates, so they stick to
the object when it (or the camera) moves.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

LAMBERT, METAL, MLI, SOLAR, MARKER = range(5)


@dataclass(frozen=True)
class Material:
    """One reflectance model with its constants (linear RGB, 0..1)."""

    kind: int
    """LAMBERT, METAL, MLI, SOLAR or MARKER."""
    diffuse: tuple[float, float, float]
    """Lambert albedo."""
    specular: tuple[float, float, float] = (0.04, 0.04, 0.04)
    """Blinn-Phong specular colour (energy-normalised lobe)."""
    shininess: float = 20.0
    """Blinn-Phong exponent; hundreds give sharp highlights."""


def _paint(r: float, g: float, b: float) -> Material:
    return Material(LAMBERT, (r, g, b), (0.03, 0.03, 0.03), 12.0)


MATERIALS: dict[str, Material] = {
    "white_paint": _paint(0.72, 0.72, 0.69),
    "light_grey_paint": _paint(0.48, 0.48, 0.48),
    "grey_paint": _paint(0.24, 0.24, 0.25),
    "dark_grey_paint": _paint(0.06, 0.06, 0.065),
    "beige_paint": _paint(0.60, 0.52, 0.38),
    "yellow_paint": _paint(0.75, 0.52, 0.04),
    "orange_paint": _paint(0.80, 0.26, 0.03),
    "red_paint": _paint(0.58, 0.04, 0.03),
    "green_paint": _paint(0.05, 0.38, 0.08),
    "blue_paint": _paint(0.04, 0.12, 0.50),
    "black_paint": _paint(0.02, 0.02, 0.02),
    "mli_gold": Material(MLI, (0.10, 0.06, 0.01), (0.95, 0.62, 0.20), 90.0),
    "mli_silver": Material(MLI, (0.07, 0.07, 0.075), (0.85, 0.86, 0.90), 90.0),
    "solar_cells": Material(SOLAR, (0.70, 0.70, 0.67), (0.04, 0.04, 0.04), 12.0),
    "bright_metal": Material(METAL, (0.05, 0.05, 0.05), (0.90, 0.90, 0.92), 300.0),
    "grey_metal": Material(METAL, (0.16, 0.16, 0.17), (0.45, 0.45, 0.47), 60.0),
    "marker_bw": Material(MARKER, (0.80, 0.80, 0.80), (0.03, 0.03, 0.03), 12.0),
    "hull_white": _paint(0.66, 0.66, 0.64),
    "hull_grey": _paint(0.40, 0.40, 0.41),
    "hull_beige": _paint(0.55, 0.50, 0.40),
    "hull_backing": _paint(0.035, 0.035, 0.04),
}
MATERIAL_NAMES: tuple[str, ...] = tuple(MATERIALS)
"""Index order used by the renderer's per-pixel material ids."""
MATERIAL_INDEX: dict[str, int] = {n: i for i, n in enumerate(MATERIAL_NAMES)}
_DIFFUSE = np.array([m.diffuse for m in MATERIALS.values()], np.float32)
_SPECULAR = np.array([m.specular for m in MATERIALS.values()], np.float32)
_SHININESS = np.array([m.shininess for m in MATERIALS.values()], np.float32)
#: Materials with a procedural texture (the rest are constant lookups).
_TEXTURED = np.array(
    [m.kind in (MLI, SOLAR, MARKER) for m in MATERIALS.values()], np.int64)

#: Fixed crinkle waves for MLI foil: directions (object frame), spatial
#: frequencies (rad/m) and phases; a fixed seed so every object crinkles alike.
_rng = np.random.default_rng(12345)
_WAVE_DIRS = _rng.normal(size=(9, 3)).astype(np.float32)
_WAVE_DIRS /= np.linalg.norm(_WAVE_DIRS, axis=1, keepdims=True)
_WAVE_K = (_WAVE_DIRS * _rng.uniform(35.0, 220.0, size=(9, 1))).astype(np.float32)
_WAVE_PHASE = _rng.uniform(0, 2 * np.pi, size=9).astype(np.float32)
_WAVE_KN = np.linalg.norm(_WAVE_K, axis=1).astype(np.float32)
_WAVE_AMP = np.float32(0.16)

SOLAR_PITCH = (0.062, 0.042)
"""Cell pitch (x, y) in metres on the panel's +z face."""
SOLAR_LINE = 0.0025
"""Width in metres of the light lines between cells."""
MARKER_CELL = 0.012
"""Side in metres of one black-or-white marker cell."""


def rows_times(a: np.ndarray, m: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``a @ m.T`` for (N, C) float32 rows and a (D, C) matrix: (N, D) float32; a
    (D, C + 1) matrix adds its last column (an affine map).  ``out``: a C-contiguous
    (N, D) float32 array to write into.

    Through cv2.transform rather than BLAS: OpenBLAS threads make these tall, thin
    products several times slower, and ten times slower when the cores are busy.
    """
    n, c = a.shape
    m = np.asarray(m, np.float32)
    d = m.shape[0]
    if n == 0:
        return np.empty((0, d), np.float32) if out is None else out
    src = np.ascontiguousarray(a, np.float32).reshape(n, 1, c)
    if out is None:
        return cv2.transform(src, m).reshape(n, d)
    if out.shape != (n, d) or out.dtype != np.float32 or not out.flags.c_contiguous:
        raise ValueError(f"rows_times: out must be C-contiguous ({n}, {d}) float32")
    cv2.transform(src, m, dst=out.reshape(n, 1, d))
    return out


def _hash2(i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Deterministic pseudo-random values in [0, 1) from integer cells."""
    h = (i.astype(np.int64) * 73856093) ^ (j.astype(np.int64) * 19349663)
    h = (h ^ (h >> 13)) * 1274126177
    return ((h & 0xFFFF).astype(np.float32)) / np.float32(65536.0)


_SINPOW = (lambda s: (np.sign(s) * np.abs(s) ** 0.4).astype(np.float32))(
    np.sin(np.linspace(0, 2 * np.pi, 65537)))
"""sign(sin)|sin|^0.4 over one period, 65536 steps (the crease shape of foil waves)."""
_FADE = np.exp(-0.8 * np.arange(20 * 256 + 1) / 256).astype(np.float32)
"""exp(-0.8 x) for x in [0, 20], 1/256 steps: the fade of waves finer than the pixel."""


def crinkle(n_obj: np.ndarray, p_obj: np.ndarray, footprint: np.ndarray,
            sel: np.ndarray | None = None) -> np.ndarray:
    """Perturb unit normals by creased foil waves of object points: the rows ``sel``
    (all when None) of (N, 3) n_obj and p_obj, (M, 3) out.

    Nine fixed waves; each contributes sign(sin)|sin|^0.4 of its phase (flat facets
    joined by sharp creases, like crumpled foil) along its direction.  footprint: (N,)
    metres one pixel covers there; waves finer than about two pixels are faded out
    (exp(-0.8 (footprint k)^2)) so distant foil does not sparkle with aliasing.  One
    compiled pass through two tables (``kernels.crinkle``).
    """
    from orbitsight.synth import kernels  # compiled code: only rendering needs it

    idx = np.arange(len(n_obj), dtype=np.int64) if sel is None else np.asarray(sel, np.int64)
    return kernels.crinkle(np.ascontiguousarray(n_obj, np.float32),
                           np.ascontiguousarray(p_obj, np.float32),
                           np.ascontiguousarray(footprint, np.float32), idx, _WAVE_K,
                           _WAVE_PHASE, _WAVE_KN, _WAVE_DIRS, _WAVE_AMP, _SINPOW, _FADE)


def _coverage(q: np.ndarray, pitch: float, width: float, fw: np.ndarray) -> np.ndarray:
    """Box-filtered coverage (N,) of lines ``width`` wide every ``pitch`` at coordinates q."""
    f = np.mod(q, pitch)
    dist = np.minimum(f, pitch - f)
    return np.clip(np.float32(0.5) + (np.float32(width / 2) - dist) / fw, 0, 1)


def _wear_textures(size: int = 512, seed: int = 2718) -> tuple[np.ndarray, np.ndarray]:
    """Tileable wear textures (fixed seed, built once at import, ~0.1 s).

    Returns ``bands`` (size, size, 4) float32: zero-mean, unit-std noise, one
    octave per channel with wavelengths of 64-128, 32-64, 16-32 and 8-16 texels
    (so a pixel footprint can fade whole octaves: cheap, alias-free LOD); and
    ``grime`` (size, size) float32 in [0, 1]: sparse dark speckles and short
    scuff strokes (1 = darkest).  Both wrap at the edges.
    """
    rng = np.random.default_rng(seed)
    f = np.fft.fftfreq(size)
    k = np.sqrt(f[:, None] ** 2 + f[None, :] ** 2)
    spec = np.fft.fft2(rng.normal(size=(size, size)))
    bands = np.empty((size, size, 4), np.float32)
    for c, lam in enumerate((64.0, 32.0, 16.0, 8.0)):
        # Smooth octave band [1 / (2 lam), 1 / lam] cycles per texel.
        x = np.log2(np.maximum(k, 1e-9) * lam)
        w = np.exp(-((x + 0.5) / 0.45) ** 2)
        b = np.fft.ifft2(spec * w).real
        bands[..., c] = (b - b.mean()) / b.std()
    grime = np.zeros((3 * size, 3 * size), np.float32)
    # Speckles: small dark dots, 1-3 texels.
    n_dots = size * size // 900
    xy = rng.uniform(size, 2 * size, size=(n_dots, 2))
    radii, vals = rng.uniform(0.6, 1.8, n_dots), rng.uniform(0.4, 1.0, n_dots)
    for (x, y), r, v in zip(xy, radii, vals, strict=True):
        cv2.circle(grime, (int(x * 16), int(y * 16)), int(r * 16), float(v), -1, cv2.LINE_AA, 4)
    # Scuffs: thin, short, mostly faint strokes in random directions.
    n_scuff = size * size // 6000
    for _ in range(n_scuff):
        x, y = rng.uniform(size, 2 * size, 2)
        a, ln = rng.uniform(0, np.pi), rng.uniform(6, 40)
        dx, dy = np.cos(a) * ln, np.sin(a) * ln
        cv2.line(grime, (int(x * 16), int(y * 16)), (int((x + dx) * 16), int((y + dy) * 16)),
                 float(rng.uniform(0.2, 0.6)), 1, cv2.LINE_AA, 4)
    grime = cv2.GaussianBlur(grime, (0, 0), 0.6)
    # Fold the 3x3 canvas onto one tile so strokes crossing an edge wrap.
    g = grime.reshape(3, size, 3, size).max(axis=(0, 2))
    return bands, np.clip(g, 0, 1).astype(np.float32)


def _wear_map() -> np.ndarray:
    """(512, 512, 2) float32 wear texture, wrapping: albedo offsets around 0.

    Channel 0 holds the fine detail (finest noise octave plus grime, faded out
    for large pixel footprints), channel 1 the three coarser octaves; about
    +-8 % albedo (std), tails capped.  Texel size: ``_WEAR_TEXEL``.
    """
    bands, grime = _wear_textures()
    amp = np.array([0.018, 0.020, 0.040, 0.068], np.float32)
    coarse = bands[..., :3] @ amp[:3]
    g = (grime - grime.mean()) * np.float32(0.30)
    fine = bands[..., 3] * amp[3] - g
    # Cap the rare Gaussian tails: wear stays a variation, never a blotch.
    np.clip(coarse, -0.12, 0.12, out=coarse)
    np.clip(fine, -0.35, 0.2, out=fine)
    return np.ascontiguousarray(np.stack((fine, coarse), axis=2), np.float32)


#: Texel size in metres: noise octaves of 10-19 cm, 5-10 cm, 2.4-5 cm and
#: 1.2-2.4 cm on the surface (a 77 cm tile); grime dots of 2-5 mm, scuffs up to 6 cm.
_WEAR_TEXEL = 0.0015
_WEAR = _wear_map()
#: Materials with wear: paints (not the background hull's) and metals.
_WORN = np.array([(m.kind == LAMBERT and not n.startswith("hull_")) or m.kind == METAL
                  for n, m in MATERIALS.items()], bool)
_IS_METAL = np.array([m.kind == METAL for m in MATERIALS.values()], bool)
_WEAR_BRUSH = 0.3
"""Metal: the lookup's first axis is compressed this much (brushed grain)."""
_WEAR_METAL_GAIN = 1.5
"""Metal: wear offsets scaled by this (its small diffuse part varies more)."""


def surface_properties(
    mat_idx: np.ndarray, p_obj: np.ndarray, n_obj: np.ndarray, footprint: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-pixel reflectance from material ids and object-frame geometry.

    mat_idx: (N,) int index into MATERIAL_NAMES; p_obj, n_obj: (N, 3) float32
    object-frame points and unit normals; footprint: (N,) float32 pixel size on
    the surface in metres (texture anti-aliasing).  Returns diffuse (N, 3),
    specular (N, 3), shininess (N,) and the perturbed normals (N, 3), object frame.

    Paints (not the background hull's) and metals carry wear: mottling, grime and
    scuffs from a tileable texture (``_WEAR``, texel ``_WEAR_TEXEL``), sampled
    tri-planarly in the object frame so the pattern sticks to the object and is the
    same in both stereo views; metal's lookup is stretched along one axis (brushed
    grain) and varies more.  The finest octave and the grime fade out once under
    ~2.5 pixels (no aliasing).  Both the lookups and the wear are one compiled pass
    (``kernels.base_reflectance``); foil, solar cells and markers follow per material.
    """
    from orbitsight.synth import kernels  # compiled code: only rendering needs it

    mat_idx = np.asarray(mat_idx, np.int16)
    p_obj = np.ascontiguousarray(p_obj, np.float32)
    n_obj = np.ascontiguousarray(n_obj, np.float32)
    footprint = np.ascontiguousarray(footprint, np.float32)
    diffuse, specular, shin, counts = kernels.base_reflectance(
        mat_idx, p_obj, n_obj, footprint, _DIFFUSE, _SPECULAR, _SHININESS, _WORN, _IS_METAL,
        _WEAR, np.float32(1.0 / _WEAR_TEXEL), np.float32(_WEAR_BRUSH),
        np.float32(_WEAR_METAL_GAIN))
    n_out = n_obj
    for mi in np.nonzero(counts * _TEXTURED)[0]:
        sel = np.nonzero(mat_idx == mi)[0]
        m = MATERIALS[MATERIAL_NAMES[mi]]
        if m.kind == MLI:
            if n_out is n_obj:
                n_out = n_obj.copy()
            n_out[sel] = crinkle(n_obj, p_obj, footprint, sel)
        elif m.kind == SOLAR:
            _solar(sel, p_obj, n_obj, footprint, diffuse, specular, shin)
        elif m.kind == MARKER:
            q = p_obj[sel]
            bit = _hash2(np.floor(q[:, 0] / MARKER_CELL), np.floor(q[:, 1] / MARKER_CELL)) > 0.5
            # Too small to resolve: average grey instead of aliasing.
            a = np.clip(footprint[sel] / MARKER_CELL, 0, 1)[:, None]
            val = np.where(bit[:, None], np.float32(0.8), np.float32(0.025))
            diffuse[sel] = val * (1 - a) + np.float32(0.41) * a
    return diffuse, specular, shin, n_out


def _solar(sel, p_obj, n_obj, footprint, diffuse, specular, shin) -> None:
    """Cells on the +z face (dark blue glass, thin light lines), paint elsewhere."""
    s = sel[n_obj[sel, 2] > 0.5]
    q = p_obj[s]
    fw = np.maximum(footprint[s], np.float32(1e-5))
    px, py = SOLAR_PITCH
    line = np.maximum(_coverage(q[:, 0], px, SOLAR_LINE, fw),
                      _coverage(q[:, 1], py, SOLAR_LINE, fw))[:, None]
    tint = _hash2(np.floor(q[:, 0] / px), np.floor(q[:, 1] / py))[:, None] * np.float32(0.012)
    cell = np.array([0.008, 0.012, 0.045], np.float32)
    cell = cell + tint * np.array([0.3, 0.5, 1.0], np.float32)
    diffuse[s] = line * np.float32(0.45) + (1 - line) * cell
    specular[s] = line * np.float32(0.05) + (1 - line) * np.float32(0.35)
    shin[s] = np.float32(300.0)


@dataclass(frozen=True)
class LightRig:
    """The orbital lighting of a scene (linear RGB irradiance, relative units)."""

    earth_dir_world: np.ndarray
    """(3,) unit vector towards the Earth's centre, world frame."""
    sun_rgb: tuple[float, float, float] = (1.0, 0.98, 0.95)
    """Irradiance of the sun on a surface facing it."""
    ambient_rgb: tuple[float, float, float] = (0.010, 0.010, 0.011)
    """Uniform fill (scattering off nearby structure)."""
    earthshine_rgb: tuple[float, float, float] = (0.045, 0.065, 0.10)
    """Weak bluish fill from the Earth's direction."""

    def colours(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(sun, Earth-shine, ambient) as (3,) float32 arrays, the order ``shade_into`` takes."""
        return (np.asarray(self.sun_rgb, np.float32), np.asarray(self.earthshine_rgb, np.float32),
                np.asarray(self.ambient_rgb, np.float32))
