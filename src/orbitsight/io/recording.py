"""Reading a recording folder (formats.md) and writing files atomically.

A recording is ``rig.json``, ``left/``, ``right/``, optional ``depth/`` and
optional ``telemetry.jsonl``.  Every problem raises RecordingError naming the
file and what is wrong with it.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from orbitsight.errors import RecordingError
from orbitsight.io.png import encode_png
from orbitsight.io.rig import Rig, load_rig

FRAME_RE = re.compile(r"^(\d{6})\.png$")


def _file_mode() -> int:
    # mkstemp creates 0600 files; published files get the usual 0666 & ~umask.
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


FILE_MODE = _file_mode()


def frame_name(frame: int) -> str:
    """File name of a frame: six digits, formats.md."""
    return f"{frame:06d}.png"


def recording_dirs(paths: list[str | Path]) -> list[Path]:
    """Recordings under each path: the path itself or its scene_* folders (as
    `orbitsight generate --scenes` writes them)."""
    out = []
    for p in map(Path, paths):
        if (p / "rig.json").is_file():
            out.append(p)
        else:
            subs = sorted(q for q in p.glob("scene_*") if (q / "rig.json").is_file())
            if not subs:
                raise RecordingError(f"{p}: no recording (rig.json) here or in scene_*/")
            out.extend(subs)
    return out


@contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it into place on success only."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@contextmanager
def atomic_dir(path: Path) -> Iterator[Path]:
    """Yield an empty hidden folder beside ``path`` (``.NAME.partial``); on success it
    replaces ``path`` whole (an old ``path`` is moved aside first and removed after), on
    failure it is removed and ``path`` is left as it was."""
    path = Path(path)
    partial, old = (path.parent / f".{path.name}.{s}" for s in ("partial", "old"))
    for stale in (partial, old):  # left by a run that was killed
        if stale.exists():
            shutil.rmtree(stale)
    partial.mkdir(parents=True)
    try:
        yield partial
        if path.exists():
            path.rename(old)
        partial.rename(path)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        if old.exists() and not path.exists():
            old.rename(path)
        raise
    shutil.rmtree(old, ignore_errors=True)


def write_json_atomic(path: Path, data, indent: int | None = None) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=indent) + "\n")


def write_png_atomic(path: Path, image: np.ndarray) -> None:
    """Write an 8-bit RGB/grey or 16-bit grey PNG (``io.png``); RGB arrays are in RGB order."""
    try:
        data = encode_png(image)
    except ValueError as e:
        raise RecordingError(f"{path}: {e}") from None
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def read_image(path: Path, expect_size: tuple[int, int] | None, depth: bool = False) -> np.ndarray:
    """Read one frame image; RGB (H, W, 3) uint8, grey (H, W) uint8, or depth (H, W) uint16."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such file")
    flags = cv2.IMREAD_UNCHANGED
    image = cv2.imread(str(path), flags)
    if image is None:
        raise RecordingError(f"{path}: not a readable image (corrupt or unsupported format)")
    if depth:
        if image.ndim != 2 or image.dtype != np.uint16:
            raise RecordingError(
                f"{path}: depth must be a single-channel 16-bit PNG, got "
                f"{image.dtype} with shape {image.shape}"
            )
    else:
        if image.dtype != np.uint8:
            raise RecordingError(f"{path}: expected 8-bit RGB or grey, got {image.dtype}")
        if image.ndim == 3 and image.shape[2] == 4:
            image = image[:, :, :3]
        if image.ndim == 3 and image.shape[2] == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
        elif image.ndim != 2:
            raise RecordingError(f"{path}: unsupported channel layout {image.shape}")
    if expect_size is not None:
        h, w = image.shape[:2]
        if (w, h) != tuple(expect_size):
            raise RecordingError(
                f"{path}: image is {w}x{h} but rig.json says {expect_size[0]}x{expect_size[1]}"
            )
    return image


@dataclass(frozen=True)
class TelemetryRecord:
    frame: int
    time: float
    T_world_cam: np.ndarray
    """(4, 4) float64 pose of the left camera in the world frame."""


def read_telemetry(path: Path) -> dict[int, TelemetryRecord]:
    """Parse ``telemetry.jsonl``; errors name the file and line."""
    out: dict[int, TelemetryRecord] = {}
    for lineno, line in enumerate(Path(path).read_text().splitlines(), start=1):
        if not line.strip():
            continue
        where = f"{path}:{lineno}"
        try:
            rec = json.loads(line)
            frame = int(rec["frame"])
            T = np.asarray(rec["T_world_cam"], dtype=np.float64)
            time = float(rec.get("time", frame))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
            raise RecordingError(f"{where}: bad telemetry record ({e})") from None
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise RecordingError(f"{where}: T_world_cam must be a finite 4x4 matrix")
        R = T[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-4):
            raise RecordingError(f"{where}: T_world_cam rotation is not orthonormal")
        if frame in out:
            raise RecordingError(f"{where}: frame {frame} appears twice")
        out[frame] = TelemetryRecord(frame, time, T)
    return out


class Recording:
    """A recording folder opened for reading; frames load lazily."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        if not self.root.is_dir():
            raise RecordingError(f"{self.root}: no such recording folder")
        self.rig: Rig = load_rig(self.root / "rig.json")
        self.frames = self._list_frames()
        tel = self.root / "telemetry.jsonl"
        self.telemetry = read_telemetry(tel) if tel.is_file() else {}

    def _list_frames(self) -> list[int]:
        left = self.root / "left"
        if not left.is_dir():
            raise RecordingError(f"{left}: missing (a recording needs left/ images)")
        frames = sorted(int(m.group(1)) for p in left.iterdir() if (m := FRAME_RE.match(p.name)))
        if not frames:
            raise RecordingError(f"{left}: no frames named NNNNNN.png")
        return frames

    @property
    def missing_frames(self) -> list[int]:
        """Frame numbers below the last one that ``left/`` lacks (frames are numbered from
        0, ``formats.md``): a gap the pipeline steps over, which ``orbitsight run`` and
        ``orbitsight depth`` report."""
        have = set(self.frames)
        return [f for f in range(self.frames[-1]) if f not in have]

    @property
    def frames_without_depth(self) -> list[int]:
        """Frames of ``left/`` that a recording with ``depth/`` has no depth image for:
        their depth comes from stereo when ``right/`` has them (``depth_for_frame``)."""
        if not self.has_depth:
            return []
        return [f for f in self.frames if not (self.root / "depth" / frame_name(f)).is_file()]

    def gap_note(self) -> str | None:
        """One line naming the frames ``left/`` lacks, and those ``depth/`` lacks, or None
        when there is no gap."""
        notes = []
        for folder, gone, what in (("left", self.missing_frames, "stepped over"),
                                   ("depth", self.frames_without_depth,
                                    "depth from stereo there")):
            if gone:
                shown = ", ".join(str(f) for f in gone[:8]) + (", ..." if len(gone) > 8 else "")
                notes.append(f"{self.root / folder}: {len(gone)} of frames 0-{self.frames[-1]} "
                             f"missing ({shown}), {what}")
        return "; ".join(notes) or None

    @property
    def has_depth(self) -> bool:
        return (self.root / "depth").is_dir()

    def left(self, frame: int) -> np.ndarray:
        return read_image(self.root / "left" / frame_name(frame), self.rig.image_size)

    def right(self, frame: int) -> np.ndarray | None:
        path = self.root / "right" / frame_name(frame)
        if not path.exists() and self.has_depth:
            return None
        return read_image(path, self.rig.image_size)

    def depth_m(self, frame: int) -> np.ndarray | None:
        """(H, W) float32 metres of ``depth/``, NaN where unknown; None without depth/."""
        if not self.has_depth:
            return None
        raw = read_image(self.root / "depth" / frame_name(frame), self.rig.image_size, depth=True)
        d = raw.astype(np.float32) * np.float32(self.rig.depth_scale)
        d[raw == 0] = np.nan
        return d

    def T_world_cam(self, frame: int) -> np.ndarray:
        """Left camera pose; without telemetry frame 0 is the world and the camera is still."""
        if not self.telemetry:
            return np.eye(4)
        if frame not in self.telemetry:
            raise RecordingError(f"{self.root / 'telemetry.jsonl'}: no record for frame {frame}")
        return self.telemetry[frame].T_world_cam

    def time(self, frame: int) -> float:
        rec = self.telemetry.get(frame)
        return rec.time if rec else float(frame)
