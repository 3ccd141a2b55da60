"""Reading a recording: frames, sizes, depth and telemetry errors name the file."""

import json

import cv2
import numpy as np
import pytest

from orbitsight.errors import RecordingError
from orbitsight.io.recording import Recording, atomic_path, read_telemetry
from orbitsight.io.rig import default_rig


@pytest.fixture
def recording(tmp_path):
    rig = default_rig(image_size=(64, 48))
    rig.save(tmp_path / "rig.json")
    for view in ("left", "right"):
        (tmp_path / view).mkdir()
        for f in range(2):
            img = np.full((48, 64, 3), 40 * f, np.uint8)
            img[..., 0] = 200  # red in RGB, stored BGR by OpenCV
            cv2.imwrite(str(tmp_path / view / f"{f:06d}.png"), img[..., ::-1])
    return tmp_path


def test_reads_frames_in_rgb(recording):
    rec = Recording(recording)
    assert rec.frames == [0, 1]
    left = rec.left(1)
    assert left.shape == (48, 64, 3) and left[0, 0, 0] == 200 and left[0, 0, 2] == 40
    np.testing.assert_array_equal(rec.T_world_cam(1), np.eye(4))  # no telemetry: still camera
    assert rec.depth_m(0) is None


def test_wrong_size_and_corrupt_image(recording):
    cv2.imwrite(str(recording / "right" / "000001.png"), np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(RecordingError, match=r"000001.png: image is 10x10 but rig.json says 64x48"):
        Recording(recording).right(1)
    (recording / "left" / "000000.png").write_bytes(b"\x89PNG garbage")
    with pytest.raises(RecordingError, match="000000.png: not a readable image"):
        Recording(recording).left(0)


def test_depth_in_metres_with_holes(recording):
    (recording / "depth").mkdir()
    d = np.full((48, 64), 1500, np.uint16)
    d[0, 0] = 0
    cv2.imwrite(str(recording / "depth" / "000000.png"), d)
    depth = Recording(recording).depth_m(0)
    assert np.isnan(depth[0, 0]) and depth[1, 1] == pytest.approx(1.5)
    cv2.imwrite(str(recording / "depth" / "000001.png"), np.zeros((48, 64), np.uint8))
    with pytest.raises(RecordingError, match="000001.png: depth must be a single-channel 16-bit"):
        Recording(recording).depth_m(1)


def test_missing_folders(tmp_path):
    with pytest.raises(RecordingError, match="no such recording folder"):
        Recording(tmp_path / "nope")
    default_rig().save(tmp_path / "rig.json")
    with pytest.raises(RecordingError, match="left: missing"):
        Recording(tmp_path)


def test_telemetry_errors(tmp_path):
    p = tmp_path / "telemetry.jsonl"
    T = np.eye(4).tolist()
    p.write_text(json.dumps({"frame": 0, "time": 0.0, "T_world_cam": T}) + "\n{bad\n")
    with pytest.raises(RecordingError, match="telemetry.jsonl:2: bad telemetry record"):
        read_telemetry(p)
    T[0][0] = 3.0
    p.write_text(json.dumps({"frame": 0, "T_world_cam": T}) + "\n")
    with pytest.raises(RecordingError, match="not orthonormal"):
        read_telemetry(p)


def test_atomic_path_keeps_old_file_on_failure(tmp_path):
    target = tmp_path / "a.json"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("boom")
    assert target.read_text() == "old"
    assert list(tmp_path.iterdir()) == [target]


def test_atomic_files_get_normal_permissions(tmp_path):
    import os
    import stat

    from orbitsight.io.recording import FILE_MODE

    with atomic_path(tmp_path / "b.json") as tmp:
        tmp.write_text("{}")
    mode = stat.S_IMODE(os.stat(tmp_path / "b.json").st_mode)
    assert mode == FILE_MODE and mode & stat.S_IRGRP


def test_atomic_dir_replaces_a_folder_whole_or_not_at_all(tmp_path):
    from orbitsight.io.recording import atomic_dir

    target = tmp_path / "points"
    target.mkdir()
    (target / "old.npz").write_text("old")
    with pytest.raises(RuntimeError), atomic_dir(target) as part:
        (part / "new.npz").write_text("half")
        raise RuntimeError("boom")
    assert [p.name for p in target.iterdir()] == ["old.npz"]
    assert [p.name for p in tmp_path.iterdir()] == ["points"]  # no hidden leftovers
    (tmp_path / ".points.partial").mkdir()  # left by a run that was killed
    with atomic_dir(target) as part:
        (part / "new.npz").write_text("new")
    assert [p.name for p in target.iterdir()] == ["new.npz"]  # the old one is gone
    assert [p.name for p in tmp_path.iterdir()] == ["points"]


def test_a_gap_in_the_frames_is_named(recording):
    assert Recording(recording).missing_frames == [] and Recording(recording).gap_note() is None
    for view in ("left", "right"):
        (recording / view / "000001.png").rename(recording / view / "000004.png")
    rec = Recording(recording)
    assert rec.frames == [0, 4] and rec.missing_frames == [1, 2, 3]
    note = f"{recording / 'left'}: 3 of frames 0-4 missing (1, 2, 3), stepped over"
    assert rec.gap_note() == note


def test_frames_a_depth_folder_lacks_are_named(recording):
    (recording / "depth").mkdir()
    cv2.imwrite(str(recording / "depth" / "000000.png"), np.full((48, 64), 1500, np.uint16))
    rec = Recording(recording)
    assert rec.frames_without_depth == [1]
    assert rec.gap_note() == (f"{recording / 'depth'}: 1 of frames 0-1 missing (1), "
                              "depth from stereo there")
