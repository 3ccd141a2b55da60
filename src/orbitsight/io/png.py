"""PNG encoding for the files the generator writes: Intel ISA-L's deflate.

A PNG is a zlib stream of filtered rows in three chunks; the costly part is the
deflate.  ISA-L (the ``isal`` package) deflates the generator's noisy camera
images about three times as fast as the zlib inside OpenCV's libpng (5.0 against
16.6 ms for a 640x480 RGB frame, 3 % larger; the 16-bit instance and depth images
come out smaller and four times as fast), so this module writes the chunks itself
around ISA-L's stream.  Every row uses the Sub filter (the difference to the pixel
on its left), which measured best for these images with both libraries.

Without ``isal`` installed, OpenCV's encoder writes the same pixels (a different
but equally valid file).
"""

from __future__ import annotations

import struct

import cv2
import numpy as np

try:
    from isal import isal_zlib
except ImportError:  # pragma: no cover - exercised by monkeypatching ISAL to None
    isal_zlib = None

ISAL = isal_zlib
"""The ISA-L zlib module in use, or None for OpenCV's encoder."""

LEVEL = 1
"""ISA-L compression level (0-3): 1 measured as small as 2 and 3 on these images."""

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_SUB = 1  # PNG filter type 1: each byte minus the byte one pixel to its left
_CV2_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1]


def _chunk(tag: bytes, payload: bytes, crc32) -> bytes:
    return (struct.pack(">I", len(payload)) + tag + payload
            + struct.pack(">I", crc32(tag + payload) & 0xFFFFFFFF))


def _sub_filtered(image: np.ndarray) -> np.ndarray:
    """(H, 1 + row bytes) uint8: each row's filter byte, then its Sub-filtered bytes
    (16-bit samples big-endian, as PNG stores them)."""
    h = image.shape[0]
    channels = image.shape[2] if image.ndim == 3 else 1
    bpp = channels * image.dtype.itemsize
    if image.dtype == np.uint16:
        image = image.astype(">u2")
    rows = np.ascontiguousarray(image).view(np.uint8).reshape(h, -1)
    out = np.empty((h, rows.shape[1] + 1), np.uint8)
    out[:, 0] = _SUB
    out[:, 1:bpp + 1] = rows[:, :bpp]
    np.subtract(rows[:, bpp:], rows[:, :-bpp], out=out[:, bpp + 1:])  # wraps mod 256
    return out


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of ``image``: (H, W, 3) uint8 RGB, or (H, W) uint8 / uint16 grey.

    Raises ValueError for any other shape or type.
    """
    image = np.asarray(image)
    rgb = image.ndim == 3 and image.shape[2] == 3
    if image.dtype not in (np.uint8, np.uint16) or not (image.ndim == 2 or rgb) or (
            rgb and image.dtype != np.uint8) or image.size == 0:
        raise ValueError(f"cannot write a {image.dtype} image of shape {image.shape} as PNG "
                         "(need (H, W, 3) uint8 RGB or (H, W) uint8/uint16)")
    if ISAL is None:
        ok, data = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if rgb else image,
                                _CV2_PARAMS)
        if not ok:
            raise ValueError(f"OpenCV could not encode a {image.dtype} image of shape "
                             f"{image.shape}")
        return data.tobytes()
    h, w = image.shape[:2]
    header = struct.pack(">IIBBBBB", w, h, 8 * image.dtype.itemsize, 2 if rgb else 0, 0, 0, 0)
    stream = ISAL.compress(_sub_filtered(image), LEVEL)
    crc = ISAL.crc32
    return (_SIGNATURE + _chunk(b"IHDR", header, crc) + _chunk(b"IDAT", stream, crc)
            + _chunk(b"IEND", b"", crc))
