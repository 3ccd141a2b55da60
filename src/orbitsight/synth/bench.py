"""Render benchmark: ``python -m orbitsight.synth.bench`` prints a timing table.

Times ``render_frame`` (both views, shadows, keypoint visibility) per stereo
frame for a few sampled scenes, split into stages, and PNG encoding of the two
images, in this one process.  Frame 0 of each scene is a warm-up (per-camera
rays, and the ray-casting BVH, which later frames of a still scene reuse).
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict

import cv2
import numpy as np

from orbitsight.io.rig import default_rig
from orbitsight.synth import kernels, render
from orbitsight.synth.scene import SceneConfig, sample_scene

STAGES: dict[str, str] = {
    "cast": "Open3D cast_rays: primary rays of both views and keypoint rays",
    "shadow": "Open3D test_occlusions: shadow rays",
    "build": "RaycastingScene construction (the BVH itself is built in the first cast)",
    "normals": "shading normals: analytic and interpolated (kernels)",
    "material": "surface_properties: material lookup and procedural textures",
    "shade": "kernels.shade_into: Blinn-Phong, ambient and Earth-shine",
    "earth": "Earth and limb radiance of the sky pixels",
    "stars": "stars",
    "sensor": "blur, noise, sRGB",
    "keypts": "keypoint visibility (less its ray casts)",
    "other": "the rest of render_frame: gathers, scatters, transforms",
}
"""Column names of the table and what each times."""
_PATCHED = {"surface_properties": "material",
            "earth_radiance": "earth", "draw_stars": "stars", "sensor": "sensor",
            "_keypoint_visibility": "keypts"}
_KERNELS = {"analytic_normals": "normals", "smooth_normals": "normals", "shade_into": "shade"}
_RC_CALLS = {"cast_rays": "cast", "test_occlusions": "shadow"}


class _Stages:
    """Exclusive seconds per stage of wrapped calls (a nested call's time goes to its own stage)."""

    def __init__(self):
        self.spent: dict[str, float] = defaultdict(float)
        self._stack: list[float] = []

    def wrap(self, key: str, fn):
        def call(*args, **kwargs):
            t0 = time.perf_counter()
            self._stack.append(0.0)
            try:
                return fn(*args, **kwargs)
            finally:
                dt = time.perf_counter() - t0
                self.spent[key] += dt - self._stack.pop()
                if self._stack:
                    self._stack[-1] += dt
        return call


class _Timed:
    """Wraps a RaycastingScene and times its ray queries as stages."""

    def __init__(self, rc, stages: _Stages):
        self._rc, self._stages = rc, stages

    def __getattr__(self, name):
        return self._stages.wrap(_RC_CALLS.get(name, name), getattr(self._rc, name))


def run(seeds: list[int], frames: int, size: tuple[int, int], check_png: str | None) -> None:
    rig = default_rig(image_size=size)
    st = _Stages()
    saved = {n: getattr(render, n) for n in (*_PATCHED, "_raycasting_scene")}
    build = st.wrap("build", saved["_raycasting_scene"])
    render._raycasting_scene = lambda *a: _Timed(build(*a), st)
    for name, key in _PATCHED.items():
        setattr(render, name, st.wrap(key, saved[name]))
    saved_k = {n: getattr(kernels, n) for n in _KERNELS}
    for name, key in _KERNELS.items():
        setattr(kernels, name, st.wrap(key, saved_k[name]))
    rows = []
    try:
        for seed in seeds:
            scene = sample_scene(seed, SceneConfig(), frames + 1, rig)
            fr = render.render_frame(scene, rig, 0)  # warm-up
            if check_png and seed == seeds[0]:
                cv2.imwrite(check_png, cv2.cvtColor(fr.left_rgb, cv2.COLOR_RGB2BGR))
            st.spent.clear()
            t_render, t_png = 0.0, 0.0
            for f in range(1, frames + 1):
                t0 = time.perf_counter()
                fr = render.render_frame(scene, rig, f)
                t_render += time.perf_counter() - t0
                t0 = time.perf_counter()
                cv2.imencode(".png", fr.left_rgb)
                cv2.imencode(".png", fr.right_rgb)
                t_png += time.perf_counter() - t0
            ms = {k: 1e3 * v / frames for k, v in st.spent.items()}
            ms["other"] = 1e3 * t_render / frames - sum(ms.values())
            tris = sum(len(o.faces) for o in scene.objects)
            rows.append((seed, scene.background, len(scene.objects), tris,
                         1e3 * t_render / frames, ms, 1e3 * t_png / frames))
    finally:
        for name, fn in saved.items():
            setattr(render, name, fn)
        for name, fn in saved_k.items():
            setattr(kernels, name, fn)
        render._SCENE_CACHE.clear()  # it holds a timed wrapper
    print(f"{size[0]}x{size[1]}, {frames} frames per scene, ray threads {render.NTHREADS}, "
          "ms per stereo frame")
    head = f"{'seed':>4} {'bg':>5} {'obj':>3} {'tris':>6} {'render':>6} " + " ".join(
        f"{k:>8}" for k in STAGES) + f" {'png':>5}"
    print(head)
    for seed, bg, n, tris, tot, ms, png in rows:
        print(f"{seed:>4} {bg:>5} {n:>3} {tris:>6} {tot:>6.0f} " + " ".join(
            f"{ms.get(k, 0.0):>8.1f}" for k in STAGES) + f" {png:>5.0f}")
    mean = {k: np.mean([r[5].get(k, 0.0) for r in rows]) for k in STAGES}
    m = np.mean([r[4] for r in rows])
    print(f"{'mean':>4} {'':>5} {'':>3} {'':>6} {m:>6.0f} " + " ".join(
        f"{mean[k]:>8.1f}" for k in STAGES) + f" {np.mean([r[6] for r in rows]):>5.0f}")
    print(f"mean render {m:.0f} ms per stereo frame ({1e3 / m:.1f} frames/s in one process)")
    for k, doc in STAGES.items():
        print(f"  {k:>8}: {doc}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--size", type=int, nargs=2, default=[640, 480], metavar=("W", "H"))
    ap.add_argument("--check-png", default="/tmp/orbitsight_render_check.png",
                    help="write the first scene's left image here ('' to skip)")
    a = ap.parse_args()
    run(a.seeds, a.frames, (a.size[0], a.size[1]), a.check_png or None)


if __name__ == "__main__":
    main()
