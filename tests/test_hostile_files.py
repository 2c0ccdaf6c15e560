"""Hostile files: images, models and configs that are devices, pipes, huge, deep or non-finite.

Every case asserts a one-line VlpSimError (or ConfigError) naming the file and
the reason, read with a bounded amount of memory and time: a device or a FIFO
is refused before a byte is read, an image before it is decoded.
"""
from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import vlp_sim as v
from vlp_sim.cli import main
from vlp_sim.errors import ConfigError, VlpSimError
from vlp_sim.io import (MAX_CONFIG_BYTES, MAX_IMAGE_PIXELS, MAX_JSON_DEPTH, MAX_MODEL_BYTES, image_header_size,
                        parse_json, read_bytes_limited, read_image)
from vlp_sim.vlp.classifier import LedIdClassifier

from helpers import PAPER_SCENE, ROOT

MODEL = ROOT / "models" / "paper_rig.json"
VLP = [sys.executable, "-m", "vlp_sim"]


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def png_declaring(w: int, h: int) -> bytes:
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0))
            + _chunk(b"IDAT", zlib.compress(b"\0" * 64)) + _chunk(b"IEND", b""))


def jpeg_declaring(w: int, h: int) -> bytes:
    sof = b"\xff\xc0" + struct.pack(">HBHHB", 11, 8, h, w, 1) + b"\x01\x11\x00"
    return b"\xff\xd8" + b"\xff\xe0" + struct.pack(">H", 16) + b"JFIF\0\x01\x01\0\0\x01\0\x01\0\0" + sof + b"\xff\xd9"


def tiff_declaring(w: int, h: int) -> bytes:
    entries = [(256, 4, 1, w), (257, 4, 1, h), (258, 3, 1, 8), (259, 3, 1, 1), (262, 3, 1, 1)]
    ifd = struct.pack("<H", len(entries)) + b"".join(struct.pack("<HHII", *e) for e in entries) + b"\0\0\0\0"
    return b"II*\0" + struct.pack("<I", 8) + ifd


def bmp_declaring(w: int, h: int) -> bytes:
    return b"BM" + struct.pack("<IHHI", 54, 0, 0, 54) + struct.pack("<IiiHHIIiiII", 40, w, h, 1, 8, 0, 0, 0, 0, 0, 0)


def webp_declaring(w: int, h: int) -> bytes:
    body = b"VP8X" + struct.pack("<I", 10) + b"\0\0\0\0" + (w - 1).to_bytes(3, "little") + (h - 1).to_bytes(3, "little")
    return b"RIFF" + struct.pack("<I", 4 + len(body)) + b"WEBP" + body


HUGE_IMAGES = {
    "png_100000": png_declaring(100000, 100000),
    "png_2p31": png_declaring(2**31 - 1, 2),
    "jpeg_65535": jpeg_declaring(65535, 65535),
    "tiff_100000": tiff_declaring(100000, 100000),
    "bmp_100000": bmp_declaring(100000, -100000),
    "pnm_100000": b"P5\n# comment\n100000 100000\n255\n" + b"\0" * 16,
    "webp_16384": webp_declaring(16384, 16384),
}


@pytest.mark.parametrize("name", HUGE_IMAGES)
def test_image_header_larger_than_the_limit_is_refused_before_decoding(tmp_path, name):
    p = tmp_path / f"{name}.img"
    p.write_bytes(HUGE_IMAGES[name])
    with pytest.raises(VlpSimError) as e:
        read_image(p)
    msg = str(e.value)
    assert "\n" not in msg and str(p) in msg and f"{MAX_IMAGE_PIXELS / 1e6:.0f} MP vlp_sim decodes" in msg


def test_huge_png_through_locate_is_one_line(tmp_path, capsys):
    p = tmp_path / "huge.png"
    p.write_bytes(png_declaring(100000, 100000))
    rc = main(["locate", str(p), "--scene", str(PAPER_SCENE)])
    cap = capsys.readouterr()
    assert rc == 2 and cap.out == "" and len(cap.err.strip().splitlines()) == 1
    assert "100000 x 100000" in cap.err


def test_header_sizes_of_real_encodings():
    img = (np.arange(37 * 53) % 251).astype(np.uint8).reshape(37, 53)
    for ext, fmt in ((".png", "PNG"), (".jpg", "JPEG"), (".tif", "TIFF"), (".bmp", "BMP"), (".pgm", "PNM"),
                     (".webp", "WebP")):
        ok, buf = cv2.imencode(ext, img)
        assert ok and image_header_size(buf.tobytes()) == (fmt, 53, 37)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])
    assert image_header_size(buf.tobytes()) == ("JPEG", 53, 37)
    ok, buf = cv2.imencode(".png", np.zeros((5, 7, 3), np.uint16))
    assert image_header_size(buf.tobytes()) == ("PNG", 7, 5) and read_image_bytes(buf.tobytes()).shape == (5, 7, 3)


def read_image_bytes(data: bytes):
    import tempfile

    with tempfile.NamedTemporaryFile(suffix=".img") as f:
        f.write(data)
        f.flush()
        return read_image(f.name)


@pytest.mark.parametrize("data,msg", [
    (b"", "empty file"),
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "damaged PNG header"),
    (b"\xff\xd8\xff\xe0\x00", "damaged JPEG header"),
    (b"\xff\xd8\xff\xd9", "JPEG without a frame header"),
    (b"II*\x00\xff\xff\xff\xff", "damaged TIFF header"),
    (b"II+\x00", "BigTIFF"),
    (b"RIFF\x00\x00\x00\x00WEBPXXXX", "WebP without"),
    (b"GIF89a" + b"\0" * 20, "format not recognised"),
    (b"%PDF-1.4", "format not recognised"),
    (png_declaring(0, 10), "empty 0 x 10 image"),
    (png_declaring(64, 64), "not a readable image"),   # IHDR fine, pixel data garbage
])
def test_damaged_image_files(tmp_path, data, msg):
    p = tmp_path / "x.png"
    p.write_bytes(data)
    with pytest.raises(VlpSimError, match=msg) as e:
        read_image(p)
    assert "\n" not in str(e.value)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from([b"\x89PNG\r\n\x1a\n", b"\xff\xd8", b"II*\x00", b"MM\x00*", b"BM", b"P5", b"RIFF", b""]),
       st.binary(max_size=200))
def test_property_random_bytes_behind_a_magic(tmp_path, magic, rest):
    p = tmp_path / "r.img"
    p.write_bytes(magic + rest)
    try:
        img = read_image(p)
    except VlpSimError as exc:
        assert "\n" not in str(exc)
    else:
        assert isinstance(img, np.ndarray) and img.size <= MAX_IMAGE_PIXELS * 3


def _special_files(tmp_path: Path) -> dict:
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    link = tmp_path / "zero_link"
    link.symlink_to("/dev/zero")
    link_fifo = tmp_path / "fifo_link"
    link_fifo.symlink_to(fifo)
    folder = tmp_path / "folder"
    folder.mkdir()
    return {"dev_zero": Path("/dev/zero"), "symlink_to_dev_zero": link, "fifo": fifo, "symlink_to_fifo": link_fifo,
            "folder": folder, "dev_null": Path("/dev/null")}


SPECIAL = ["dev_zero", "symlink_to_dev_zero", "fifo", "symlink_to_fifo", "folder", "dev_null"]


@pytest.mark.parametrize("kind", SPECIAL)
def test_special_files_are_refused_unread(tmp_path, kind):
    p = _special_files(tmp_path)[kind]
    for fn in (lambda: read_image(p), lambda: LedIdClassifier.load(p), lambda: v.load_scene(p),
               lambda: read_bytes_limited(p, 1024, "file")):
        with pytest.raises(VlpSimError) as e:
            fn()
        msg = str(e.value)
        assert "\n" not in msg and ("not a regular file" in msg or "is a folder" in msg or "not a file" in msg), msg


@pytest.mark.parametrize("argv", [
    ["locate", "{f}", "--scene", str(PAPER_SCENE)],
    ["locate", str(ROOT / "README.md"), "--scene", "{f}"],
    ["locate", str(ROOT / "README.md"), "--scene", str(PAPER_SCENE), "--model", "{f}"],
    ["dataset", "{f}", "--out", "{tmp}/out"],
    ["evaluate-id", "{f}", "{tmp}", "--out", "{tmp}/ev"],
])
@pytest.mark.parametrize("kind", ["symlink_to_dev_zero", "fifo"])
def test_cli_with_device_or_fifo_inputs_is_quick_and_one_line(tmp_path, argv, kind):
    """In a subprocess with a timeout: a regression must not hang the suite nor eat the memory."""
    f = _special_files(tmp_path)[kind]
    cmd = VLP + [a.format(f=f, tmp=tmp_path) for a in argv]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert str(f) in lines[0] or "not a file" in lines[0] or "not a regular file" in lines[0], lines[0]


def test_oversized_files_are_refused_by_size(tmp_path):
    """Sparse files over the limits: refused from the size, without reading them."""
    big_model = tmp_path / "big.json"
    with open(big_model, "wb") as fh:
        fh.truncate(MAX_MODEL_BYTES + 1)
    with pytest.raises(VlpSimError, match=f"more than the {MAX_MODEL_BYTES} bytes"):
        LedIdClassifier.load(big_model)
    big_cfg = tmp_path / "big.toml"
    with open(big_cfg, "wb") as fh:
        fh.truncate(MAX_CONFIG_BYTES + 1)
    with pytest.raises(ConfigError, match=f"more than the {MAX_CONFIG_BYTES} bytes"):
        v.load_scene(big_cfg)


def _model_doc() -> dict:
    return json.loads(MODEL.read_text())


@pytest.mark.parametrize("name,make,msg", [
    ("deep_nesting", lambda: '{"a": ' + "[" * 5000 + "]" * 5000 + "}", f"nested more than {MAX_JSON_DEPTH}"),
    ("deep_100", lambda: '{"a": ' + "[" * 100 + "]" * 100 + "}", f"nested more than {MAX_JSON_DEPTH}"),
    ("overflow_1e999", lambda: MODEL.read_text().replace('"schema": 1', '"schema": 1e999'), "out of range"),
    ("nan", lambda: MODEL.read_text().replace('"schema": 1', '"schema": NaN'), "non-finite"),
    ("infinity", lambda: MODEL.read_text().replace('"schema": 1', '"schema": -Infinity'), "non-finite"),
    ("huge_int", lambda: MODEL.read_text().replace('"schema": 1', '"schema": ' + "9" * 5000), "not a vlp_sim"),
    ("utf16", lambda: MODEL.read_text().encode("utf-16"), "not a vlp_sim JSON model"),
    ("empty", lambda: b"", "empty file"),
    ("whitespace", lambda: b"   \n", "empty file"),
    ("list", lambda: "[1, 2, 3]", "does not start with '{'"),
    ("truncated", lambda: MODEL.read_text()[:200], "not a vlp_sim JSON model"),
    ("payload_list", lambda: json.dumps({**_model_doc(), "payload": [1, 2]}), "payload or payload_sha256 missing"),
    ("edited", lambda: MODEL.read_text().replace('"C": 1.0', '"C": 2.0'), "SHA-256 does not match"),
    ("pickle", lambda: b"\x80\x04\x95" + b"\0" * 20, "pickle"),
])
def test_hostile_model_files(tmp_path, name, make, msg):
    data = make()
    p = tmp_path / f"{name}.json"
    p.write_bytes(data if isinstance(data, bytes) else data.encode())
    with pytest.raises(VlpSimError, match=msg) as e:
        LedIdClassifier.load(p)
    assert "\n" not in str(e.value) and str(p) in str(e.value)


def test_consistent_checksum_with_deep_payload_is_still_refused(tmp_path):
    """Depth is checked before anything recurses over the payload (recomputing the checksum would)."""
    import hashlib

    doc = _model_doc()
    deep = []
    for _ in range(200):
        deep = [deep]
    doc["payload"]["info"] = {"x": deep}
    body = json.dumps(doc["payload"], sort_keys=True)   # a checksum the attacker recomputed
    doc["payload_sha256"] = hashlib.sha256(body.encode()).hexdigest()
    p = tmp_path / "deep.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(VlpSimError, match="nested more than"):
        LedIdClassifier.load(p)


@settings(max_examples=60, deadline=None)
@given(st.recursive(st.one_of(st.none(), st.booleans(), st.integers(), st.floats(allow_nan=False),
                              st.text(max_size=5)),
                    lambda c: st.one_of(st.lists(c, max_size=3), st.dictionaries(st.text(max_size=4), c, max_size=3)),
                    max_leaves=20))
def test_property_json_documents_parse_or_refuse(doc):
    text = json.dumps({"payload": doc})
    try:
        out = parse_json(text, "doc")
    except VlpSimError as exc:
        assert "\n" not in str(exc)
    else:
        assert out == {"payload": doc}


@pytest.mark.parametrize("text,msg", [
    ("a = " + "[" * 3000 + "]" * 3000, "nested too deeply"),
    ("\xff\xfe", "not UTF-8"),
    ("x = 1e999", None),      # TOML parses it to inf: the Section getters refuse it where it is read
])
def test_hostile_toml(tmp_path, text, msg):
    p = tmp_path / "c.toml"
    p.write_bytes(text.encode("latin-1") if text.startswith("\xff") else text.encode())
    if msg is None:
        from vlp_sim.config import Section, load_toml
        with pytest.raises(ConfigError, match="finite"):
            Section(load_toml(p), p).number("x")
        return
    with pytest.raises(ConfigError, match=msg) as e:
        v.load_scene(p)
    assert "\n" not in str(e.value)
