"""io.png: the generator's PNG writer gives files any decoder reads back exactly."""

import struct
import zlib

import cv2
import numpy as np
import pytest

from orbitsight.errors import RecordingError
from orbitsight.io import png
from orbitsight.io.recording import write_png_atomic

RNG = np.random.default_rng(3)
IMAGES = {
    "rgb noise": RNG.integers(0, 256, (37, 53, 3), dtype=np.uint8),
    "rgb 1x1": np.array([[[1, 2, 250]]], np.uint8),
    "grey ramp": np.tile(np.arange(256, dtype=np.uint8), (5, 2)),
    "u16 full range": RNG.integers(0, 65536, (29, 41), dtype=np.uint16),
    "u16 one column": np.arange(0, 65535, 4369, dtype=np.uint16).reshape(-1, 1),
}


@pytest.fixture(params=["isal", "opencv"])
def encoder(request, monkeypatch):
    if request.param == "opencv":
        monkeypatch.setattr(png, "ISAL", None)
    elif png.ISAL is None:
        pytest.skip("isal is not installed")
    return request.param


def _chunks(data: bytes):
    """(tag, payload) of each chunk, checking the signature and every CRC."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    i, out = 8, []
    while i < len(data):
        (n,) = struct.unpack(">I", data[i:i + 4])
        tag, payload = data[i + 4:i + 8], data[i + 8:i + 8 + n]
        (crc,) = struct.unpack(">I", data[i + 8 + n:i + 12 + n])
        assert crc == zlib.crc32(tag + payload), tag
        out.append((tag, payload))
        i += 12 + n
    return out


@pytest.mark.parametrize("name", IMAGES)
def test_opencv_reads_back_the_same_pixels(name, encoder):
    image = IMAGES[name]
    back = cv2.imdecode(np.frombuffer(png.encode_png(image), np.uint8), cv2.IMREAD_UNCHANGED)
    if image.ndim == 3:
        back = cv2.cvtColor(back, cv2.COLOR_BGR2RGB)
    assert back.dtype == image.dtype and np.array_equal(back, image)


@pytest.mark.parametrize("name", IMAGES)
def test_chunks_and_rows_follow_the_png_specification(name):
    # Read with zlib alone (not libpng): header fields, CRCs, and Sub-filtered rows.
    if png.ISAL is None:
        pytest.skip("isal is not installed")
    image = IMAGES[name]
    chunks = _chunks(png.encode_png(image))
    assert [t for t, _ in chunks] == [b"IHDR", b"IDAT", b"IEND"]
    w, h, depth, colour, comp, filt, lace = struct.unpack(">IIBBBBB", chunks[0][1])
    assert (w, h) == (image.shape[1], image.shape[0])
    assert (depth, colour) == (8 * image.dtype.itemsize, 2 if image.ndim == 3 else 0)
    assert (comp, filt, lace) == (0, 0, 0)
    raw = np.frombuffer(zlib.decompress(chunks[1][1]), np.uint8).reshape(h, -1)
    assert np.all(raw[:, 0] == 1)  # Sub filter on every row
    bpp = (3 if image.ndim == 3 else 1) * image.dtype.itemsize
    rows = raw[:, 1:].astype(np.int64)
    for x in range(bpp, rows.shape[1]):  # undo Sub: add the byte one pixel to the left
        rows[:, x] = (rows[:, x] + rows[:, x - bpp]) % 256
    big_endian = image.astype(">u2") if image.dtype == np.uint16 else image
    assert np.array_equal(rows.astype(np.uint8).ravel(), big_endian.view(np.uint8).ravel())


@pytest.mark.parametrize("bad", [np.zeros((4, 4), np.float32), np.zeros((4, 4, 4), np.uint8),
                                 np.zeros((4, 4, 3), np.uint16), np.zeros((0, 4), np.uint8),
                                 np.zeros(5, np.uint8)])
def test_unwritable_images_are_refused_and_nothing_is_written(bad, tmp_path, encoder):
    with pytest.raises(ValueError, match="cannot write"):
        png.encode_png(bad)
    path = tmp_path / "x.png"
    with pytest.raises(RecordingError, match="x.png"):
        write_png_atomic(path, bad)
    assert list(tmp_path.iterdir()) == []


def test_isal_files_are_about_as_small_as_opencvs(monkeypatch):
    # A noisy synthetic camera image: ISA-L's level 1 must stay within 10 % of
    # OpenCV's level 1 (measured: 3 % larger on rendered frames).
    if png.ISAL is None:
        pytest.skip("isal is not installed")
    yy, xx = np.mgrid[0:120, 0:160]
    smooth = np.stack([xx, yy, xx + yy], axis=2) * 0.7
    image = np.clip(smooth + RNG.normal(0, 3, smooth.shape), 0, 255).astype(np.uint8)
    ours = len(png.encode_png(image))
    monkeypatch.setattr(png, "ISAL", None)
    theirs = len(png.encode_png(image))
    assert ours < 1.10 * theirs, (ours, theirs)
