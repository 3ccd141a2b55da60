"""Semi-global matching on a rectified pair: disparity with a per-pixel validity.

Pipeline (each step can only remove pixels, never invent them):
SGBM with sub-pixel (1/16 px) disparity -> left-right consistency (the right
view's disparity from the mirrored pair, or OpenCV's internal check) ->
texture mask (textureless sky is invalid, not guessed) -> speckle filter.
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import cv2
import numpy as np

from orbitsight.errors import OrbitsightError
from orbitsight.stereo.config import StereoConfig

_MODES = {
    "sgbm": cv2.StereoSGBM_MODE_SGBM,
    "3way": cv2.StereoSGBM_MODE_SGBM_3WAY,
    "hh": cv2.StereoSGBM_MODE_HH,
    "hh4": cv2.StereoSGBM_MODE_HH4,
}
#: OpenCV's fixed-point disparity scale.
DISP_SCALE = 16


@dataclass(frozen=True)
class DisparityResult:
    """Disparity of the rectified left view."""

    disparity: np.ndarray
    """(H, W) float32 pixels, rectified left grid, x_right = x_left - d; NaN where invalid."""
    valid: np.ndarray
    """(H, W) bool: the disparity passed every check."""
    timings_ms: dict = field(default_factory=dict, compare=False)
    """Milliseconds per step: 'match_left', 'match_right', 'checks'."""
    loose: np.ndarray | None = None
    """(H, W) float32 like ``disparity`` but without the edge band
    (``StereoConfig.obstacle_layer``); None when not asked for."""


def to_grey(image: np.ndarray) -> np.ndarray:
    """(H, W) uint8 from an (H, W) or (H, W, 3) RGB uint8 image."""
    if image.ndim == 3:
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    return image


def make_matcher(cfg: StereoConfig, min_disparity: int, num_disparities: int):
    """The configured matcher for grey images (one channel): cv2.StereoSGBM, or
    cv2.StereoBM for ``mode='bm'``; both give int16 disparities x16 with the same
    invalid value, so everything after matching is shared."""
    bs = cfg.block_size
    disp12 = int(np.ceil(cfg.lr_max_diff_px)) if cfg.lr_check == "internal" else -1
    if cfg.mode == "bm":
        bm = cv2.StereoBM.create(numDisparities=num_disparities, blockSize=bs)
        bm.setMinDisparity(min_disparity)
        bm.setPreFilterType(cv2.StereoBM_PREFILTER_XSOBEL)
        bm.setPreFilterCap(cfg.pre_filter_cap)
        bm.setUniquenessRatio(cfg.uniqueness_ratio)
        bm.setTextureThreshold(0)  # the texture mask below does this job for both
        bm.setDisp12MaxDiff(disp12)
        bm.setSpeckleWindowSize(0)  # done after our own checks, below
        bm.setSpeckleRange(0)
        return bm
    return cv2.StereoSGBM.create(
        minDisparity=min_disparity,
        numDisparities=num_disparities,
        blockSize=bs,
        P1=int(round(cfg.p1_scale * bs * bs)),
        P2=int(round(cfg.p2_scale * bs * bs)),
        disp12MaxDiff=disp12,
        preFilterCap=cfg.pre_filter_cap,
        uniquenessRatio=cfg.uniqueness_ratio,
        speckleWindowSize=0,  # done after our own checks, below
        speckleRange=0,
        mode=_MODES[cfg.mode],
    )


@contextmanager
def _threads(n: int | None):
    if n is None:
        yield
        return
    old = cv2.getNumThreads()
    cv2.setNumThreads(n)
    try:
        yield
    finally:
        cv2.setNumThreads(old)


def _raw(sgbm, left: np.ndarray, right: np.ndarray, pad: int) -> np.ndarray:
    """int16 fixed-point disparity of ``left`` against ``right``, zero-padded by ``pad``."""
    if pad:
        left = cv2.copyMakeBorder(left, 0, 0, pad, 0, cv2.BORDER_CONSTANT, value=0)
        right = cv2.copyMakeBorder(right, 0, 0, pad, 0, cv2.BORDER_CONSTANT, value=0)
    raw = sgbm.compute(left, right)
    return raw[:, pad:] if pad else raw


def texture_mask(
    grey: np.ndarray, window: int, threshold: float, sigma: float = 0.0
) -> np.ndarray:
    """(H, W) bool: mean |d/dx| of the image, Gaussian-smoothed by ``sigma`` px,
    over a window is at least ``threshold`` grey levels per pixel."""
    img = grey.astype(np.float32)
    if sigma > 0:
        # Sensor noise is independent per pixel and view; smoothing removes it but keeps edges.
        img = cv2.GaussianBlur(img, (0, 0), sigma)
    # Sobel 3x3 has gain 4 on a unit ramp; scale so the threshold is in grey levels/px.
    mag = np.abs(cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3, scale=0.25))
    mean = cv2.blur(mag, (window, window)) if window > 1 else mag
    return mean >= threshold


def near_jump(disp: np.ndarray, valid: np.ndarray, margin: int, jump_px: float) -> np.ndarray:
    """(H, W) bool: a valid disparity within ``margin`` px differs by more than ``jump_px``.

    SGBM's window fattens the foreground across depth edges by about half a
    block; this band is where most wrong disparities live.
    """
    k = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * margin + 1, 2 * margin + 1))
    lo = cv2.erode(np.where(valid, disp, np.float32(1e6)).astype(np.float32), k)
    hi = cv2.dilate(np.where(valid, disp, np.float32(-1e6)).astype(np.float32), k)
    return (hi - lo > jump_px) & (hi > -1e5) & (lo < 1e5)


def lr_consistent(
    disp_left: np.ndarray, disp_right: np.ndarray, max_diff: float
) -> np.ndarray:
    """(H, W) bool: d_L(x) agrees with d_R(x - d_L(x)) within ``max_diff`` px.

    Both inputs are (H, W) float32 with NaN where invalid; ``disp_right`` is the
    right view's disparity (x_left = x_right + d).
    """
    h, w = disp_left.shape
    x = np.arange(w, dtype=np.float32)[None, :]
    xr = np.rint(x - np.nan_to_num(disp_left, nan=0.0)).astype(np.int32)
    inside = (xr >= 0) & (xr < w) & np.isfinite(disp_left)
    dr = np.take_along_axis(disp_right, np.clip(xr, 0, w - 1), axis=1)
    with np.errstate(invalid="ignore"):
        return inside & (np.abs(disp_left - dr) <= max_diff)


def sample_disparity(
    disp: np.ndarray, map_x: np.ndarray, map_y: np.ndarray, min_weight: float = 0.5,
    max_spread_px: float = 1.0,
) -> np.ndarray:
    """Validity-aware bilinear sampling of a NaN-invalid (H, W) float32 disparity.

    map_x, map_y: (H', W') float32 sample coordinates. Returns (H', W') float32,
    NaN where less than ``min_weight`` of the bilinear weight is valid or the
    sample differs from its nearest neighbour by more than ``max_spread_px``
    (it would straddle a depth edge).
    """
    h, w = disp.shape
    both = np.empty((h, w, 2), np.float32)
    valid = np.isfinite(disp, out=np.empty((h, w), bool))
    np.copyto(both[..., 0], disp)
    both[..., 0][~valid] = 0.0
    both[..., 1] = valid
    # One two-channel remap: weighted sum of valid disparities and the weight itself.
    s = cv2.remap(both, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                  borderValue=0)
    near = cv2.remap(disp, map_x, map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=float("nan"))
    with np.errstate(invalid="ignore", divide="ignore"):
        d = s[..., 0] / s[..., 1]
        bad = ~((s[..., 1] >= min_weight) & (np.abs(d - near) <= max_spread_px))
    d[bad] = np.nan
    return d


def match(
    left_rect: np.ndarray,
    right_rect: np.ndarray,
    cfg: StereoConfig,
    disparity_range: tuple[int, int],
) -> DisparityResult:
    """Disparity of a rectified pair, in full-resolution pixels.

    left_rect, right_rect: (H, W) or (H, W, 3) uint8, rectified, same size.
    disparity_range: (min_disparity, num_disparities) in full-resolution pixels
    (StereoConfig.disparity_range).
    """
    if left_rect.shape[:2] != right_rect.shape[:2]:
        raise OrbitsightError(
            f"left image is {left_rect.shape[1]}x{left_rect.shape[0]} but right image is "
            f"{right_rect.shape[1]}x{right_rect.shape[0]}"
        )
    s = cfg.downscale
    gl, gr = to_grey(left_rect), to_grey(right_rect)
    if s == 1:
        return _match_grey(gl, gr, cfg, disparity_range, 1)
    h, w = gl.shape
    t0 = time.perf_counter()
    small = (w // s, h // s)
    gls = cv2.resize(gl, small, interpolation=cv2.INTER_AREA)
    grs = cv2.resize(gr, small, interpolation=cv2.INTER_AREA)
    lo, num = disparity_range
    lo_s = lo // s
    num_s = 16 * math.ceil((math.ceil((lo + num) / s) - lo_s) / 16)
    res_t = (time.perf_counter() - t0) * 1e3
    res = _match_grey(gls, grs, cfg, (lo_s, num_s), s)
    t1 = time.perf_counter()
    mx = np.broadcast_to((np.arange(w, dtype=np.float32) + 0.5) * small[0] / w - 0.5, (h, w))
    my = np.broadcast_to(((np.arange(h, dtype=np.float32) + 0.5) * small[1] / h - 0.5)[:, None],
                         (h, w))
    mx, my = np.ascontiguousarray(mx), np.ascontiguousarray(my)
    disp = sample_disparity(res.disparity, mx, my) * np.float32(w / small[0])
    loose = (None if res.loose is None
             else sample_disparity(res.loose, mx, my) * np.float32(w / small[0]))
    timings = dict(res.timings_ms)
    # Resizing both views and upsampling the result count as "checks".
    timings["checks"] += (time.perf_counter() - t1) * 1e3 + res_t
    return DisparityResult(disp, np.isfinite(disp), timings, loose)


def _match_grey(
    gl: np.ndarray,
    gr: np.ndarray,
    cfg: StereoConfig,
    disparity_range: tuple[int, int],
    scale: int,
) -> DisparityResult:
    """Match grey images that are ``scale`` times smaller than full resolution;
    pixel thresholds of ``cfg`` are in full-resolution pixels."""
    lo, num = disparity_range
    if num < 16 or num % 16:
        raise OrbitsightError(f"num_disparities must be a positive multiple of 16, got {num}")
    invalid_raw = (lo - 1) * DISP_SCALE
    pad = lo + num if cfg.pad_left else 0
    timings: dict[str, float] = {}
    sgbm = make_matcher(cfg, lo, num)
    with _threads(cfg.threads):
        t0 = time.perf_counter()
        raw = _raw(sgbm, gl, gr, pad)
        t1 = time.perf_counter()
        timings["match_left"] = (t1 - t0) * 1e3
        valid = raw > invalid_raw
        if cfg.range_end_px > 0:
            end = int(round(cfg.range_end_px / scale * DISP_SCALE))
            valid &= (raw >= lo * DISP_SCALE + end) & (raw <= (lo + num - 1) * DISP_SCALE - end)
        if cfg.edge_margin_px > 0:
            # On SGBM's own (dense) output, before any check thins it: a textureless
            # interior still carries the jump that marks the edge band.
            d = raw.astype(np.float32) / DISP_SCALE
            jump = near_jump(d, valid, cfg.edge_margin_px, cfg.edge_jump_px / scale)
        if cfg.lr_check == "flip":
            # Mirrored, the right view becomes a "left" view with x_right' = x_left' - d.
            raw_r = _raw(sgbm, np.ascontiguousarray(gr[:, ::-1]),
                         np.ascontiguousarray(gl[:, ::-1]), pad)[:, ::-1]
            t2 = time.perf_counter()
            timings["match_right"] = (t2 - t1) * 1e3
            t1 = t2
            disp_l = np.where(valid, raw.astype(np.float32) / DISP_SCALE, np.nan)
            disp_r = np.where(raw_r > invalid_raw, raw_r.astype(np.float32) / DISP_SCALE, np.nan)
            valid &= lr_consistent(disp_l, disp_r, cfg.lr_max_diff_px / scale)
        else:
            timings["match_right"] = 0.0
        if cfg.texture_threshold > 0:
            textured = texture_mask(
                gl, cfg.texture_window, cfg.texture_threshold, cfg.texture_sigma_px
            )
            if cfg.texture_erode_px > 0:
                k = 2 * cfg.texture_erode_px + 1
                textured = cv2.erode(textured.view(np.uint8), np.ones((k, k), np.uint8)) > 0
            valid &= textured
        loose = None
        if cfg.obstacle_layer:  # every check but the edge band; not the range's far end
            far = raw >= int(round((lo + cfg.obstacle_far_px / scale) * DISP_SCALE))
            loose = _speckled(raw, valid & far, invalid_raw, cfg, scale)[0]
        if cfg.edge_margin_px > 0:
            valid &= ~jump
        disp, valid = _speckled(raw, valid, invalid_raw, cfg, scale)
        timings["checks"] = (time.perf_counter() - t1) * 1e3
    return DisparityResult(disp, valid, timings, loose)


def _speckled(raw: np.ndarray, valid: np.ndarray, invalid_raw: int, cfg: StereoConfig,
              scale: int) -> tuple[np.ndarray, np.ndarray]:
    """(disparity float32 px with NaN, valid) of SGBM's fixed-point ``raw`` where
    ``valid``, after the speckle filter."""
    raw = np.ascontiguousarray(np.where(valid, raw, np.int16(invalid_raw)).astype(np.int16))
    if cfg.speckle_window > 0:
        max_diff = int(round(cfg.speckle_range_px / scale * DISP_SCALE))
        cv2.filterSpeckles(raw, invalid_raw, cfg.speckle_window, max_diff)
        valid = raw > invalid_raw
    disp = np.where(valid, raw.astype(np.float32) / DISP_SCALE, np.float32(np.nan))
    return disp.astype(np.float32), valid
