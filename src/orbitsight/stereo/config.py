"""Parameters of stage 1 (stereo depth): one frozen dataclass and its presets.

The defaults are chosen for the orbital workspace (docs/stereo.md has the sweep
that chose them): black sky with no texture must come out invalid, foil is
specular, parts are thin, and targets lie 0.4-3 m from a 0.12 m, f ~ 554 px rig,
i.e. 22-166 px of disparity at 640x480.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from orbitsight.errors import OrbitsightError

#: Matcher modes by name: OpenCV StereoSGBM's four, or "bm" for cv2.StereoBM.
SGBM_MODES = ("sgbm", "3way", "hh", "hh4", "bm")
#: How the left-right consistency check is done.
LR_CHECKS = ("flip", "internal", "none")


@dataclass(frozen=True)
class StereoConfig:
    """Semi-global matching, consistency checks and filtering for one stereo pair."""

    z_min_m: float = 0.4
    """Nearest depth to search (metres); sets the largest disparity f*b/z_min."""
    z_max_m: float = 3.0
    """Farthest depth to search (metres); sets the smallest disparity f*b/z_max."""
    min_disparity: int | None = None
    """Override: smallest disparity searched (px); None derives it from z_max_m."""
    num_disparities: int | None = None
    """Override: width of the search range (px, rounded up to a multiple of 16);
    None derives it from z_min_m. Middlebury Cones needs min 0, num 64."""
    block_size: int = 5
    """SGBM matching window side (odd, px)."""
    p1_scale: float = 8.0
    """P1 = p1_scale * block_size^2: penalty for a 1 px disparity change."""
    p2_scale: float = 96.0
    """P2 = p2_scale * block_size^2: penalty for larger jumps (smoothness)."""
    mode: str = "3way"
    """StereoSGBM mode: 'sgbm' (5 paths), '3way' (fastest), 'hh' (8 paths), 'hh4';
    or 'bm': OpenCV's local block matcher (cv2.StereoBM, no smoothness term, P1 and
    P2 unused; block_size >= 5)."""
    pre_filter_cap: int = 31
    """Clip of the x-derivative prefilter (OpenCV preFilterCap)."""
    uniqueness_ratio: int = 15
    """Best cost must beat the second best by this percentage, else invalid."""
    lr_check: str = "flip"
    """'flip': match the mirrored pair for the right-view disparity and compare;
    'internal': OpenCV's disp12MaxDiff check from the same cost volume; 'none'."""
    lr_max_diff_px: float = 0.5
    """Largest |d_left(x) - d_right(x - d)| kept by the left-right check (px)."""
    range_end_px: float = 1.0
    """Disparities within this (px) of either end of the search range are invalid:
    a surface outside the range (the Earth far behind) piles up there."""
    texture_window: int = 9
    """Side of the box window over which texture (mean |d/dx|) is measured (px)."""
    texture_sigma_px: float = 1.0
    """Gaussian smoothing (px) before measuring texture, so sensor noise in the
    black sky does not count as texture."""
    texture_threshold: float = 1.0
    """Mean |d/dx| (grey levels/px) below which a pixel is textureless (sky): invalid.
    1.0 after the renderer's paint wear: on unseen seeds 90011-90013 it gives target
    density 41-72 % at bad-1px 2.3-5.0 %, against 27-41 % at 2.2-6.0 % for 2.5."""
    edge_margin_px: int = 3
    """Pixels within this distance of a disparity jump are invalid (edge fattening)."""
    edge_jump_px: float = 1.5
    """A disparity change larger than this (px) within the margin counts as a jump."""
    texture_erode_px: int = 0
    """Also invalidate pixels within this distance (px) of textureless ones."""
    speckle_window: int = 150
    """Connected blobs smaller than this (px) are removed (cv2.filterSpeckles)."""
    speckle_range_px: float = 2.0
    """Neighbouring disparities within this (px) belong to the same blob."""
    pad_left: bool = True
    """Pad the pair on the left so border columns get their (truncated) search
    range instead of OpenCV's invalid band of num_disparities columns."""
    downscale: int = 1
    """Match at 1/downscale resolution (1 or 2); disparities are scaled back to
    full-resolution pixels. 2 is ~4x faster and coarser."""
    threads: int | None = None
    """cv2.setNumThreads during matching; None leaves OpenCV's setting."""
    obstacle_layer: bool = False
    """Also give the depth without the edge band (``DepthFrame.loose``), every other
    check kept, for the map's obstacle layer: the band takes most of a small plate's
    depth (docs/stereo.md, *The obstacle layer*).  The pipeline turns it on when its
    map looks for obstacles (``ObstacleConfig.loose_depth``)."""
    obstacle_far_px: float = 3.0
    """The obstacle layer also drops disparities within this (px) of the search range's
    far end: a surface beyond ``z_max_m`` is matched there, a few pixels off (map92003's
    hull at 3.5 m came out at 2.87-2.94 m, 1.6-2.2 px above the range's start, and
    became two map obstacles of 2 600-3 300 points)."""

    def __post_init__(self):
        def bad(msg: str):
            raise OrbitsightError(f"StereoConfig.{msg}")

        if self.mode not in SGBM_MODES:
            bad(f"mode must be one of {SGBM_MODES}, got {self.mode!r}")
        if self.lr_check not in LR_CHECKS:
            bad(f"lr_check must be one of {LR_CHECKS}, got {self.lr_check!r}")
        if self.mode == "bm" and not 5 <= self.block_size <= 255:
            bad(f"block_size must be 5-255 with mode 'bm', got {self.block_size}")
        if self.block_size < 1 or self.block_size % 2 == 0:
            bad(f"block_size must be odd and >= 1, got {self.block_size}")
        if not 0 < self.z_min_m < self.z_max_m:
            bad(f"z_min_m, z_max_m need 0 < z_min < z_max, got {self.z_min_m}, {self.z_max_m}")
        if self.downscale not in (1, 2, 4):
            bad(f"downscale must be 1, 2 or 4, got {self.downscale}")
        if self.num_disparities is not None and self.num_disparities < 1:
            bad(f"num_disparities must be >= 1, got {self.num_disparities}")
        if self.min_disparity is not None and self.min_disparity < 0:
            bad(f"min_disparity must be >= 0, got {self.min_disparity}")

    def disparity_range(self, f_px: float, baseline_m: float) -> tuple[int, int]:
        """(min_disparity, num_disparities) for SGBM; num is a multiple of 16."""
        d_lo = f_px * baseline_m / self.z_max_m
        d_hi = f_px * baseline_m / self.z_min_m
        lo = self.min_disparity if self.min_disparity is not None else max(0, math.floor(d_lo) - 1)
        if self.num_disparities is not None:
            num = self.num_disparities
        else:
            num = math.ceil(d_hi) + 2 - lo
        return int(lo), int(16 * math.ceil(num / 16))

    def replace(self, **changes) -> StereoConfig:
        return replace(self, **changes)


#: Named presets; the default is the tested configuration.
PRESETS: dict[str, StereoConfig] = {
    "default": StereoConfig(),
    # Middlebury 2003 pairs: no metric calibration, disparities 0-60 px, no black
    # sky; the texture mask and edge band (tuned for the sky and the renderer's
    # hard edges) are off so density is not thrown away.
    "middlebury": StereoConfig(
        min_disparity=0, num_disparities=64, texture_threshold=0.0, edge_margin_px=0,
        lr_max_diff_px=1.0,
    ),
    # Speed over density: OpenCV's built-in left-right check, one SGBM pass.
    "fast": StereoConfig(lr_check="internal"),
    # Speed first: OpenCV's block matcher, one pass with its own left-right check; the
    # 15-px block and uniqueness 5 keep the targets' density near the default's
    # (docs/stereo.md, *Block matching*).
    "bm": StereoConfig(mode="bm", block_size=15, uniqueness_ratio=5, lr_check="internal"),
}
