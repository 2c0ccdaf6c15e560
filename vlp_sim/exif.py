"""EXIF orientation of image files, for readers that decode pixels as stored.

``cv2.imdecode`` with ``cv2.IMREAD_UNCHANGED`` (needed to keep 16-bit PNG and TIFF
frames) ignores the EXIF Orientation tag, while ``cv2.IMREAD_COLOR`` applies it: the
same JPEG then comes out in two orientations. :func:`orientation` reads the tag
(TIFF tag 274 in IFD0) from a JPEG's APP1 Exif segment or a TIFF file's own header,
and :func:`apply_orientation` turns the stored array into the displayed one, as
OpenCV's own decoder does for ``IMREAD_COLOR``.

A module of its own: a small byte-level parser with no other dependency, tested on
synthetic files.
"""
from __future__ import annotations

import struct

import cv2
import numpy as np

__all__ = ["orientation", "apply_orientation"]

_TAG_ORIENTATION = 274


def _tiff_orientation(buf: bytes, base: int) -> int:
    """Orientation from a TIFF structure starting at ``base`` of ``buf``; 1 when absent."""
    if len(buf) < base + 8:
        return 1
    order = buf[base:base + 2]
    if order == b"II":
        e = "<"
    elif order == b"MM":
        e = ">"
    else:
        return 1
    if struct.unpack(e + "H", buf[base + 2:base + 4])[0] != 42:
        return 1
    ifd = base + struct.unpack(e + "I", buf[base + 4:base + 8])[0]
    if len(buf) < ifd + 2:
        return 1
    n = struct.unpack(e + "H", buf[ifd:ifd + 2])[0]
    for i in range(n):
        ent = ifd + 2 + 12 * i
        if len(buf) < ent + 12:
            break
        tag, typ, count = struct.unpack(e + "HHI", buf[ent:ent + 8])
        if tag == _TAG_ORIENTATION and typ == 3 and count >= 1:   # SHORT, in the value field
            val = struct.unpack(e + "H", buf[ent + 8:ent + 10])[0]
            return int(val) if 1 <= val <= 8 else 1
    return 1


def orientation(data: bytes) -> int:
    """EXIF orientation (1-8) of an encoded image; 1 (as stored) when it has none.

    Parameters
    ----------
    data : bytes
        The file's contents (JPEG or TIFF; other formats give 1).
    """
    if data[:2] == b"\xff\xd8":
        i = 2
        while i + 4 <= len(data):
            if data[i] != 0xFF:
                return 1
            marker = data[i + 1]
            if marker in (0xD9, 0xDA):     # end of image, start of scan: no more metadata
                return 1
            if marker == 0x01 or 0xD0 <= marker <= 0xD7:
                i += 2
                continue
            size = struct.unpack(">H", data[i + 2:i + 4])[0]
            if marker == 0xE1 and data[i + 4:i + 10] == b"Exif\x00\x00":
                return _tiff_orientation(data[:i + 2 + size], i + 10)
            i += 2 + size
        return 1
    if data[:4] in (b"II*\x00", b"MM\x00*"):
        return _tiff_orientation(data, 0)
    return 1


def apply_orientation(img: np.ndarray, tag: int) -> np.ndarray:
    """The displayed image for a stored array and its EXIF orientation ``tag``.

    1: as stored; 2: mirrored left-right; 3: rotated 180 degrees; 4: mirrored top-bottom;
    5: transposed; 6: rotated 90 degrees clockwise; 7: transverse (transposed and
    rotated 180 degrees); 8: rotated 90 degrees counter-clockwise.
    """
    if tag == 2:
        return cv2.flip(img, 1)
    if tag == 3:
        return cv2.rotate(img, cv2.ROTATE_180)
    if tag == 4:
        return cv2.flip(img, 0)
    if tag == 5:
        return np.ascontiguousarray(np.swapaxes(img, 0, 1))
    if tag == 6:
        return cv2.rotate(img, cv2.ROTATE_90_CLOCKWISE)
    if tag == 7:
        return cv2.flip(np.ascontiguousarray(np.swapaxes(img, 0, 1)), -1)
    if tag == 8:
        return cv2.rotate(img, cv2.ROTATE_90_COUNTERCLOCKWISE)
    return img
