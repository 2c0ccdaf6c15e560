"""Crash-safe file output: every file is written under a temporary name and renamed.

A reader (or a resumed run) therefore sees either the old file, the complete
new one, or nothing: never half a frame.
"""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import cv2
import numpy as np


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


_FILE_MODE = 0o666 & ~_umask()  # what open() would give: mkstemp's 0600 is too strict


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same folder and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, _FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def remove_stale_temporaries(folder: str | Path) -> int:
    """Delete the temporary files a killed writer left in ``folder`` (recursively).

    Returns the number removed. Only names this module creates (``.NAME.XXXX.part``
    and ``.NAME.XXXX.part.exr``) are touched.
    """
    n = 0
    for pattern in (".*.part", ".*.part.exr"):
        for p in Path(folder).rglob(pattern):
            if p.is_file():
                p.unlink(missing_ok=True)
                n += 1
    return n


def to_jsonable(obj):
    """Convert numpy scalars and arrays inside ``obj`` to plain Python."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    return obj


def json_bytes(obj) -> bytes:
    """Deterministic JSON (sorted keys, fixed float repr) as UTF-8 bytes."""
    return (json.dumps(to_jsonable(obj), indent=2, sort_keys=True, allow_nan=False) + "\n").encode()


def png_bytes(image: np.ndarray, compression: int = 3) -> bytes:
    """Encode an 8- or 16-bit grey or BGR image as PNG."""
    ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, int(compression)])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def write_exr(path: str | Path, image: np.ndarray, channel: str = "Y") -> None:
    """Write a linear float32 single-channel image as OpenEXR (channel ``Y``)."""
    import OpenEXR

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part.exr", dir=path.parent)
    os.close(fd)
    try:
        header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
        channels = {channel: np.ascontiguousarray(image, dtype=np.float32)}
        OpenEXR.File(header, channels).write(tmp)
        os.chmod(tmp, _FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def exr_bytes(image: np.ndarray, channel: str = "Y") -> bytes:
    """A linear float32 single-channel image encoded as OpenEXR (the bytes :func:`write_exr` writes)."""
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "f.exr"
        write_exr(p, image, channel)
        return p.read_bytes()


def read_exr(path: str | Path, channel: str = "Y") -> np.ndarray:
    """Read one channel of an OpenEXR file as float32."""
    import OpenEXR

    with OpenEXR.File(str(path)) as f:
        return np.array(f.channels()[channel].pixels, dtype=np.float32)


def read_image(path: str | Path) -> np.ndarray:
    """Read an image file (a rendered frame or a camera photo), with clear errors for bad files.

    Returns the image as it is meant to be viewed: grey, or BGR with any alpha
    dropped; 8 or 16 bit; turned upright by the file's EXIF orientation tag
    (phones often store the sensor's pixels as read out and record the
    rotation in the tag), so what a camera file calls the stored image
    (docs/design.md section 12) is this array.

    Raises
    ------
    VlpSimError
        Missing, empty, truncated or non-image files.
    """
    from .errors import VlpSimError

    p = Path(path)
    if not p.exists():
        raise VlpSimError(f"{path}: file not found")
    if not p.is_file():
        raise VlpSimError(f"{path}: not a file")
    data = p.read_bytes()
    if not data:
        raise VlpSimError(f"{path}: empty file")
    # ANYDEPTH | ANYCOLOR keeps 16-bit and grey data as IMREAD_UNCHANGED does, but
    # (unlike it) applies the EXIF orientation; alpha comes back dropped.
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_ANYDEPTH | cv2.IMREAD_ANYCOLOR)
    if img is None:
        raise VlpSimError(f"{path}: not a readable image (truncated or not PNG/JPEG/TIFF...)")
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, :3]
    return img
