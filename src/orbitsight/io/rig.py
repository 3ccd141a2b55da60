"""The stereo rig of a recording: ``rig.json`` as formats.md fixes it.

Conventions (written once): OpenCV camera axes (x right, y down, z forward),
pixel centres at integer coordinates, ``T_a_b`` maps frame b to frame a.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from orbitsight.errors import CalibrationError

DEFAULT_SIZE = (640, 480)
DEFAULT_BASELINE_M = 0.12
#: 60 degrees horizontal field of view at 640 px, a common machine-vision lens.
DEFAULT_HFOV_DEG = 60.0


@dataclass(frozen=True)
class Rig:
    """A calibrated stereo pair (or a single RGB-D camera when ``K_right`` is unused)."""

    image_size: tuple[int, int]
    """(width, height) in pixels, shared by both cameras."""
    K_left: np.ndarray
    """(3, 3) float64 intrinsics of the left camera."""
    dist_left: np.ndarray
    """(5,) float64 OpenCV distortion (k1, k2, p1, p2, k3) of the left camera."""
    K_right: np.ndarray
    """(3, 3) float64 intrinsics of the right camera."""
    dist_right: np.ndarray
    """(5,) float64 distortion of the right camera."""
    T_right_left: np.ndarray
    """(4, 4) float64: left-camera coordinates to right-camera coordinates."""
    depth_scale: float = 0.001
    """Metres per unit of the 16-bit depth images."""
    extra: dict = field(default_factory=dict, compare=False)
    """Fields of rig.json beyond the contract, kept verbatim."""

    @property
    def width(self) -> int:
        return self.image_size[0]

    @property
    def height(self) -> int:
        return self.image_size[1]

    @property
    def baseline(self) -> float:
        """Distance between the optical centres in metres."""
        return float(np.linalg.norm(self.T_right_left[:3, 3]))

    @property
    def is_distorted(self) -> bool:
        return bool(np.any(self.dist_left != 0) or np.any(self.dist_right != 0))

    def K(self, view: str) -> np.ndarray:
        return self.K_left if view == "left" else self.K_right

    def dist(self, view: str) -> np.ndarray:
        return self.dist_left if view == "left" else self.dist_right

    def T_view_left(self, view: str) -> np.ndarray:
        """(4, 4) transform from the left camera frame to ``view``'s frame."""
        return np.eye(4) if view == "left" else self.T_right_left

    def to_json(self) -> dict:
        def cam(K, d):
            return {"K": K.tolist(), "dist": d.tolist()}

        out = {
            "image_size": list(self.image_size),
            "left": cam(self.K_left, self.dist_left),
            "right": cam(self.K_right, self.dist_right),
            "T_right_left": self.T_right_left.tolist(),
            "depth_scale": self.depth_scale,
        }
        out.update(self.extra)
        return out

    def save(self, path: Path) -> None:
        Path(path).write_text(json.dumps(self.to_json(), indent=2) + "\n")


def default_rig(
    baseline: float = DEFAULT_BASELINE_M,
    image_size: tuple[int, int] = DEFAULT_SIZE,
    hfov_deg: float = DEFAULT_HFOV_DEG,
    dist: tuple[float, ...] | None = None,
    depth_scale: float = 0.001,
) -> Rig:
    """A horizontal rig, identical cameras; rectified when ``dist`` is None."""
    if baseline <= 0 or not math.isfinite(baseline):
        raise CalibrationError(f"baseline must be a positive number of metres, got {baseline}")
    w, h = image_size
    if w < 16 or h < 16:
        raise CalibrationError(f"image size {w}x{h} is too small (at least 16x16)")
    f = (w / 2) / math.tan(math.radians(hfov_deg) / 2)
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]], dtype=np.float64)
    d = np.zeros(5) if dist is None else np.asarray(dist, dtype=np.float64)
    T = np.eye(4)
    T[0, 3] = -baseline
    return Rig((int(w), int(h)), K, d, K.copy(), d.copy(), T, depth_scale)


def _matrix(value, shape, where: str) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise CalibrationError(f"{where}: not a numeric matrix ({e})") from None
    if a.shape != shape:
        raise CalibrationError(f"{where}: expected shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise CalibrationError(f"{where}: contains NaN or infinity")
    return a


def _check_K(K: np.ndarray, size: tuple[int, int], where: str) -> None:
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise CalibrationError(f"{where}: focal lengths must be positive, got {K[0, 0]}, {K[1, 1]}")
    # a small skew K[0, 1] is allowed; anything else off the pattern is not
    if K[2].tolist() != [0.0, 0.0, 1.0] or K[1, 0] != 0 or abs(K[0, 1]) > K[0, 0]:
        raise CalibrationError(f"{where}: not an intrinsic matrix [[fx,0,cx],[0,fy,cy],[0,0,1]]")
    w, h = size
    if not (0 <= K[0, 2] <= w and 0 <= K[1, 2] <= h):
        raise CalibrationError(
            f"{where}: principal point ({K[0, 2]}, {K[1, 2]}) lies outside the {w}x{h} image"
        )


def rig_from_json(data: dict, where: str = "rig.json") -> Rig:
    """Parse and validate a rig.json object; errors name ``where`` and the field."""
    if not isinstance(data, dict):
        raise CalibrationError(f"{where}: expected a JSON object")
    for key in ("image_size", "left", "right", "T_right_left"):
        if key not in data:
            raise CalibrationError(f"{where}: missing field '{key}'")
    size = data["image_size"]
    if (
        not isinstance(size, list)
        or len(size) != 2
        or not all(isinstance(v, int) and v > 0 for v in size)
    ):
        raise CalibrationError(f"{where}: image_size must be [width, height] positive integers")
    size = (int(size[0]), int(size[1]))
    cams = []
    for view in ("left", "right"):
        cam = data[view]
        if not isinstance(cam, dict) or "K" not in cam:
            raise CalibrationError(f"{where}: {view} must be an object with 'K' (and 'dist')")
        K = _matrix(cam["K"], (3, 3), f"{where}: {view}.K")
        _check_K(K, size, f"{where}: {view}.K")
        d = np.asarray(cam.get("dist", [0, 0, 0, 0, 0]), dtype=np.float64).ravel()
        if d.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(d)):
            raise CalibrationError(f"{where}: {view}.dist must be 4, 5, 8, 12 or 14 finite numbers")
        if d.size < 5:
            d = np.concatenate([d, np.zeros(5 - d.size)])
        cams.append((K, d))
    T = _matrix(data["T_right_left"], (4, 4), f"{where}: T_right_left")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
        raise CalibrationError(f"{where}: T_right_left rotation is not a proper rotation matrix")
    if not np.allclose(T[3], [0, 0, 0, 1]):
        raise CalibrationError(f"{where}: T_right_left last row must be [0, 0, 0, 1]")
    depth_scale = data.get("depth_scale", 0.001)
    if not isinstance(depth_scale, int | float) or not depth_scale > 0:
        raise CalibrationError(f"{where}: depth_scale must be a positive number")
    known = {"image_size", "left", "right", "T_right_left", "depth_scale"}
    extra = {k: v for k, v in data.items() if k not in known}
    return Rig(size, cams[0][0], cams[0][1], cams[1][0], cams[1][1], T, float(depth_scale), extra)


def load_rig(path: str | Path) -> Rig:
    """Read ``rig.json``; a missing or malformed file raises CalibrationError naming it."""
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"{path}: no such file")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise CalibrationError(f"{path}: not valid JSON (line {e.lineno}: {e.msg})") from None
    return rig_from_json(data, str(path))
