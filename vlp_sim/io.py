"""Crash-safe file output and bounded file input.

Output: every file is written under a temporary name and renamed, so a reader
(or a resumed run) sees either the old file, the complete new one, or nothing:
never half a frame. A failed write (full disk, file-size limit, an unwritable
folder) removes its temporary and raises one :class:`~vlp_sim.errors.VlpSimError`.

Input: every file vlp_sim reads (configs, models, labels, manifests, images) is
opened without blocking, checked to be a regular file (so ``/dev/zero``, a FIFO
or a symlink to either is refused before any byte is read) and read with at most
a stated number of bytes; JSON is refused when nested deeper than
:data:`MAX_JSON_DEPTH` or when it holds non-finite numbers; an image is refused
when its header declares more than :data:`MAX_IMAGE_PIXELS` pixels, before it is
decoded. The limits are listed in docs/design.md section 15.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import stat
import struct
import tempfile
from pathlib import Path

import cv2
import numpy as np

from .errors import VlpSimError

#: Largest TOML config (scene, dataset, experiment, codebook) read (bytes).
MAX_CONFIG_BYTES = 16 * 1024 * 1024
#: Largest JSON file (labels, shard manifest, card, config record) read (bytes).
MAX_JSON_BYTES = 256 * 1024 * 1024
#: Largest LED-ID model file read (bytes); the shipped ones are a few kB.
MAX_MODEL_BYTES = 32 * 1024 * 1024
#: Largest image file read (bytes).
MAX_IMAGE_BYTES = 1024 * 1024 * 1024
#: Largest image decoded (pixels, from the file's header): 2**27 = 134 MP, above
#: today's 108 MP phone sensors; a 16-bit colour image of that size is 0.8 GB.
MAX_IMAGE_PIXELS = 1 << 27
#: Deepest nesting of arrays and objects accepted in a JSON file (vlp_sim's own
#: files nest at most 6 deep).
MAX_JSON_DEPTH = 64


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


_FILE_MODE = 0o666 & ~_umask()  # what open() would give: mkstemp's 0600 is too strict


def _write_error(path: Path, exc: OSError) -> VlpSimError:
    reason = exc.strerror or str(exc)
    return VlpSimError(f"cannot write {path}: {reason}")


def make_folder(path: str | Path, what: str = "") -> Path:
    """Create folder ``path`` (and its parents) or raise one :class:`VlpSimError` saying why not."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise VlpSimError(f"{what + ': ' if what else ''}{path} exists and is not a folder") from None
    except OSError as exc:
        raise VlpSimError(f"{what + ': ' if what else ''}cannot create folder {path}: "
                          f"{exc.strerror or exc}") from None
    if not path.is_dir():
        raise VlpSimError(f"{what + ': ' if what else ''}{path} is not a folder")
    return path


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same folder and a rename.

    Raises
    ------
    VlpSimError
        The folder cannot be created or written, the disk is full, the process's
        file-size limit is reached, or ``path`` is a folder: the temporary is
        removed and nothing appears under ``path``.
    """
    path = Path(path)
    make_folder(path.parent)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    except OSError as exc:
        raise _write_error(path, exc) from None
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, _FILE_MODE)
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(exc, OSError):
            raise _write_error(path, exc) from None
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
    make_folder(path.parent)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part.exr", dir=path.parent)
    except OSError as exc:
        raise _write_error(path, exc) from None
    os.close(fd)
    try:
        header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
        channels = {channel: np.ascontiguousarray(image, dtype=np.float32)}
        OpenEXR.File(header, channels).write(tmp)
        os.chmod(tmp, _FILE_MODE)
        os.replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise _write_error(path, exc) from None
        if isinstance(exc, RuntimeError):  # OpenEXR reports a short write as RuntimeError
            raise VlpSimError(f"cannot write {path}: {' '.join(str(exc).split())[:160]}") from None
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


# -- bounded input -----------------------------------------------------------------

def _describe_mode(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISFIFO(mode):
        return "a pipe (FIFO)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def _a(what: str) -> str:
    return ("an " if what[:1].lower() in "aeiou" else "a ") + what


def read_bytes_limited(path: str | Path, limit: int, what: str = "file") -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes.

    The file is opened without blocking (a FIFO cannot hang the open), checked
    with ``fstat`` to be a regular file (devices such as ``/dev/zero``, pipes and
    folders are refused, also behind a symlink) and read with at most
    ``limit + 1`` bytes, so a file that grows while being read is refused too.

    Parameters
    ----------
    path : path
        The file.
    limit : int
        Largest size accepted (bytes).
    what : str
        What the file is, for the message ("model", "frame", ...).

    Raises
    ------
    VlpSimError
        One line naming the file and the reason.
    """
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise VlpSimError(f"{p}: file not found") from None
    except IsADirectoryError:
        raise VlpSimError(f"{p}: is a folder, not {_a(what)}") from None
    except OSError as exc:
        raise VlpSimError(f"{p}: {what} cannot be opened ({exc.strerror or exc})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise VlpSimError(f"{p}: is {_describe_mode(st.st_mode)}, not a regular file (only regular files "
                              f"are read as {_a(what)})")
        if st.st_size > limit:
            raise VlpSimError(f"{p}: {st.st_size} bytes, more than the {limit} bytes read for {_a(what)}")
        chunks, n = [], 0
        while n <= limit:
            b = os.read(fd, min(1 << 20, limit + 1 - n))
            if not b:
                break
            chunks.append(b)
            n += len(b)
        if n > limit:
            raise VlpSimError(f"{p}: more than the {limit} bytes read for {_a(what)}")
        return b"".join(chunks)
    except OSError as exc:
        raise VlpSimError(f"{p}: {what} cannot be read ({exc.strerror or exc})") from None
    finally:
        os.close(fd)


def sha256_file(path: str | Path, limit: int = MAX_IMAGE_BYTES, what: str = "file") -> tuple[str, int]:
    """(hex SHA-256, size in bytes) of a regular file of at most ``limit`` bytes (see :func:`read_bytes_limited`)."""
    data = read_bytes_limited(path, limit, what)
    return hashlib.sha256(data).hexdigest(), len(data)


def _json_depth_ok(obj, max_depth: int) -> bool:
    stack = [(obj, 1)]
    while stack:
        o, d = stack.pop()
        if isinstance(o, dict):
            if d > max_depth:
                return False
            stack.extend((v, d + 1) for v in o.values())
        elif isinstance(o, list):
            if d > max_depth:
                return False
            stack.extend((v, d + 1) for v in o)
    return True


def _finite_float(text: str) -> float:
    v = float(text)
    if not math.isfinite(v):
        raise ValueError(f"number {text} is out of range (not a finite float)")
    return v


def _no_constant(name: str):
    raise ValueError(f"non-finite number {name}")


def parse_json(data: bytes | str, where: str, max_depth: int = MAX_JSON_DEPTH):
    """Parse JSON text, refusing non-finite numbers (``NaN``, ``Infinity``, ``1e999``) and deep nesting.

    Raises
    ------
    VlpSimError
        ``"<where>: not valid JSON (...)"`` in one line.
    """
    try:
        text = data.decode("utf-8") if isinstance(data, (bytes, bytearray)) else data
        obj = json.loads(text, parse_float=_finite_float, parse_constant=_no_constant)
    except RecursionError:
        raise VlpSimError(f"{where}: JSON nested more than {max_depth} levels deep") from None
    except (UnicodeDecodeError, ValueError) as exc:
        msg = " ".join(str(exc).split())[:160]
        raise VlpSimError(f"{where}: not valid JSON ({msg})") from None
    if not _json_depth_ok(obj, max_depth):
        raise VlpSimError(f"{where}: JSON nested more than {max_depth} levels deep")
    return obj


def read_json(path: str | Path, limit: int = MAX_JSON_BYTES, what: str = "JSON file"):
    """A JSON file read with :func:`read_bytes_limited` and :func:`parse_json`."""
    return parse_json(read_bytes_limited(path, limit, what), str(path))


def image_header_size(data: bytes) -> tuple[str, int, int]:
    """Format and size (width, height in px) that an image file's header declares.

    Reads PNG (IHDR), JPEG (the SOF marker), TIFF (the first IFD), BMP, PNM
    (P1-P6) and WebP headers only; nothing is decoded.

    Raises
    ------
    VlpSimError
        A format other than these, or a header that is truncated or inconsistent.
    """
    n = len(data)
    fmt = "image"
    try:
        if data[:8] == b"\x89PNG\r\n\x1a\n":
            fmt = "PNG"
            if data[12:16] != b"IHDR":
                raise ValueError("PNG without an IHDR chunk first")
            w, h = struct.unpack(">II", data[16:24])
            return "PNG", w, h
        if data[:2] == b"\xff\xd8":
            fmt = "JPEG"
            i = 2
            while i + 4 <= n:
                if data[i] != 0xFF:
                    raise ValueError("JPEG marker expected")
                m = data[i + 1]
                if m == 0xFF:          # fill byte
                    i += 1
                    continue
                if m in (0x01, *range(0xD0, 0xD8)):
                    i += 2
                    continue
                seg = struct.unpack(">H", data[i + 2:i + 4])[0]
                if seg < 2:
                    raise ValueError("JPEG segment length < 2")
                if 0xC0 <= m <= 0xCF and m not in (0xC4, 0xC8, 0xCC):
                    h, w = struct.unpack(">HH", data[i + 5:i + 9])
                    return "JPEG", w, h
                if m in (0xDA, 0xD9):
                    break
                i += 2 + seg
            raise ValueError("JPEG without a frame header (SOF) before the image data")
        if data[:4] in (b"II*\x00", b"MM\x00*"):
            fmt = "TIFF"
            e = "<" if data[:2] == b"II" else ">"
            off = struct.unpack(e + "I", data[4:8])[0]
            cnt = struct.unpack(e + "H", data[off:off + 2])[0]
            w = h = None
            for k in range(cnt):
                tag, typ, _count = struct.unpack(e + "HHI", data[off + 2 + 12 * k: off + 10 + 12 * k])
                raw = data[off + 10 + 12 * k: off + 14 + 12 * k]
                val = struct.unpack(e + "H", raw[:2])[0] if typ == 3 else struct.unpack(e + "I", raw)[0]
                if tag == 256:
                    w = val
                elif tag == 257:
                    h = val
            if w is None or h is None:
                raise ValueError("TIFF without ImageWidth/ImageLength in its first IFD")
            return "TIFF", w, h
        if data[:4] in (b"II+\x00", b"MM\x00+"):
            raise ValueError("BigTIFF is not supported")
        if data[:2] == b"BM":
            fmt = "BMP"
            w, h = struct.unpack("<ii", data[18:26])
            return "BMP", abs(w), abs(h)
        if data[:1] == b"P" and data[1:2] in b"123456" and n > 2:
            fmt = "PNM"
            tokens, i = [], 2
            while len(tokens) < 2 and i < min(n, 4096):
                c = data[i:i + 1]
                if c == b"#":
                    while i < n and data[i:i + 1] not in b"\r\n":
                        i += 1
                elif c.isspace():
                    i += 1
                else:
                    j = i
                    while j < n and not data[j:j + 1].isspace() and data[j:j + 1] != b"#":
                        j += 1
                    tokens.append(int(data[i:j]))
                    i = j
            if len(tokens) < 2:
                raise ValueError("PNM header without width and height")
            return "PNM", tokens[0], tokens[1]
        if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
            fmt = "WebP"
            chunk = data[12:16]
            if chunk == b"VP8X":
                w = 1 + int.from_bytes(data[24:27], "little")
                h = 1 + int.from_bytes(data[27:30], "little")
            elif chunk == b"VP8L":
                b = int.from_bytes(data[21:25], "little")
                w, h = 1 + (b & 0x3FFF), 1 + ((b >> 14) & 0x3FFF)
            elif chunk == b"VP8 ":
                w, h = struct.unpack("<HH", data[26:30])
                w, h = w & 0x3FFF, h & 0x3FFF
            else:
                raise ValueError("WebP without a VP8/VP8L/VP8X chunk")
            return "WebP", w, h
    except (struct.error, IndexError, ValueError) as exc:
        msg = str(exc) if isinstance(exc, ValueError) and str(exc) else "truncated header"
        raise VlpSimError(f"damaged {fmt} header ({msg})") from None
    raise VlpSimError("format not recognised (expected PNG, JPEG, TIFF, BMP, PNM or WebP)")


def read_image(path: str | Path) -> np.ndarray:
    """Read an image file (a rendered frame or a camera photo), with clear errors for bad files.

    Returns the image as it is meant to be viewed: grey, or BGR with any alpha
    dropped; 8 or 16 bit; turned upright by the file's EXIF orientation tag
    (phones often store the sensor's pixels as read out and record the
    rotation in the tag), so what a camera file calls the stored image
    (docs/design.md section 12) is this array. The file is read with :func:`read_bytes_limited` (at most
    :data:`MAX_IMAGE_BYTES`) and its header checked (:func:`image_header_size`)
    against :data:`MAX_IMAGE_PIXELS` before anything is decoded.

    Raises
    ------
    VlpSimError
        Missing, empty, truncated, oversized, non-regular or non-image files.
    """
    if not isinstance(path, (str, Path)):
        raise TypeError(f"read_image: path must be a str or Path, got {type(path).__name__}")
    p = Path(path)
    data = read_bytes_limited(p, MAX_IMAGE_BYTES, "image")
    if not data:
        raise VlpSimError(f"{path}: empty file")
    try:
        fmt, w, h = image_header_size(data)
    except VlpSimError as exc:
        raise VlpSimError(f"{path}: not a readable image: {exc}") from None
    if w <= 0 or h <= 0:
        raise VlpSimError(f"{path}: {fmt} header declares an empty {w} x {h} image")
    if w * h > MAX_IMAGE_PIXELS:
        raise VlpSimError(f"{path}: {fmt} header declares {w} x {h} = {w * h / 1e6:.1f} MP, more than the "
                          f"{MAX_IMAGE_PIXELS / 1e6:.0f} MP vlp_sim decodes")
    try:
        # ANYDEPTH | ANYCOLOR keeps 16-bit and grey data as IMREAD_UNCHANGED does, but
        # (unlike it) applies the EXIF orientation; alpha comes back dropped.
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_ANYDEPTH | cv2.IMREAD_ANYCOLOR)
    except cv2.error as exc:
        msg = " ".join(str(exc).split())[-160:]
        raise VlpSimError(f"{path}: OpenCV cannot decode this {fmt} ({msg})") from None
    if img is None:
        raise VlpSimError(f"{path}: not a readable image (truncated or damaged {fmt})")
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, :3]
    return img


def photo_iso(path: str | Path) -> float | None:
    """A photo's EXIF ISO speed (ISOSpeedRatings, tag 34855), None when the file holds none.

    Read with Pillow (matplotlib's dependency); unreadable metadata counts as none.
    """
    try:
        from PIL import Image

        with Image.open(path) as im:
            v = im.getexif().get_ifd(0x8769).get(34855)
    except (ImportError, OSError, ValueError, SyntaxError):
        return None
    if isinstance(v, (tuple, list)):
        v = v[0] if v else None
    return float(v) if isinstance(v, (int, float)) and v > 0 else None
