"""Render benchmark: ``python -m orbitsight.synth.bench`` prints a timing table.

Times ``render_frame`` (both views, shadows, keypoint visibility) per stereo
frame for a few sampled scenes, the share spent inside Open3D's ray casting,
and PNG encoding of the two images, in this one process.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from orbitsight.io.rig import default_rig
from orbitsight.synth import render
from orbitsight.synth.scene import SceneConfig, sample_scene


class _Timed:
    """Wraps a RaycastingScene and adds the seconds spent in its calls to ``spent``."""

    def __init__(self, rc, spent: list[float]):
        self._rc, self._spent = rc, spent

    def __getattr__(self, name):
        fn = getattr(self._rc, name)

        def call(*args, **kwargs):
            t0 = time.perf_counter()
            out = fn(*args, **kwargs)
            self._spent.append(time.perf_counter() - t0)
            return out

        return call


def run(seeds: list[int], frames: int, size: tuple[int, int], check_png: str | None) -> None:
    rig = default_rig(image_size=size)
    spent: list[float] = []
    build = render._raycasting_scene
    render._raycasting_scene = lambda *a: _Timed(build(*a), spent)
    rows = []
    try:
        for seed in seeds:
            scene = sample_scene(seed, SceneConfig(), frames + 1, rig)
            fr = render.render_frame(scene, rig, 0)  # warm the per-camera ray cache
            if check_png and seed == seeds[0]:
                cv2.imwrite(check_png, cv2.cvtColor(fr.left_rgb, cv2.COLOR_RGB2BGR))
            t_render, t_o3d, t_png = [], [], []
            for f in range(1, frames + 1):
                spent.clear()
                t0 = time.perf_counter()
                fr = render.render_frame(scene, rig, f)
                t_render.append(time.perf_counter() - t0)
                t_o3d.append(sum(spent))
                t0 = time.perf_counter()
                cv2.imencode(".png", fr.left_rgb)
                cv2.imencode(".png", fr.right_rgb)
                t_png.append(time.perf_counter() - t0)
            tris = sum(len(o.faces) for o in scene.objects)
            rows.append((seed, scene.background, len(scene.objects), tris,
                         1e3 * np.mean(t_render), 1e3 * np.mean(t_o3d), 1e3 * np.mean(t_png)))
    finally:
        render._raycasting_scene = build
    print(f"{size[0]}x{size[1]}, {frames} frames per scene, ray threads {render.NTHREADS}")
    print(f"{'seed':>4} {'background':>10} {'objects':>7} {'triangles':>9} "
          f"{'render ms':>9} {'open3d ms':>9} {'png ms':>6}")
    for r in rows:
        print(f"{r[0]:>4} {r[1]:>10} {r[2]:>7} {r[3]:>9} {r[4]:>9.0f} {r[5]:>9.0f} {r[6]:>6.0f}")
    m = np.mean([r[4] for r in rows])
    print(f"mean render {m:.0f} ms per stereo frame ({1e3 / m:.1f} frames/s in one process)")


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
