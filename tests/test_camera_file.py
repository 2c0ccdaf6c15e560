"""Real cameras as files (cameras/*.toml), the scene's [camera] model hook, and EXIF orientation."""
from __future__ import annotations

import struct

import cv2
import numpy as np
import pytest

import vlp_sim as v
from vlp_sim.io import read_image
from vlp_sim.sim.camera import Camera
from vlp_sim.sim.camera_file import load_camera_file, stored_camera

from helpers import ROOT


def test_lumia_file_gives_the_stored_portrait_camera():
    cf = load_camera_file(ROOT / "cameras" / "lumia_1020.toml")
    assert (cf.native.width, cf.native.height, cf.native.rolling_axis) == (7712, 4352, "rows")
    c = cf.camera
    # Photos are stored portrait: 4352 wide, 7712 high, sensor rows along image columns.
    assert (c.width, c.height, c.rolling_axis) == (4352, 7712, "columns")
    assert (c.fx, c.fy) == (5620.0, 5620.0)
    assert (c.cx, c.cy) == ((4352 - 1) / 2, (7712 - 1) / 2)
    assert c.row_time_s == pytest.approx(1 / 47540, rel=1e-12)
    # The effective exposure measured on the photos' stripes (scripts/fit_luxapose_profiles.py),
    # shorter than the EXIF ExposureTime (1/16667 s).
    assert 0.6 / 16667 < c.exposure_s <= 1 / 16667
    # The measured lens and processing (the file's [optics] and [imaging]).
    assert c.optics.psf_sigma_px > 0 and cf.imaging.output == "rgb" and cf.imaging.jpeg_quality == 95


def test_iphone5_file():
    c = load_camera_file(ROOT / "cameras" / "iphone5_back.toml").camera
    assert (c.width, c.height, c.fx, c.rolling_axis) == (3264, 2448, 2950.0, "rows")
    assert c.row_time_s == pytest.approx(1 / 55556, rel=1e-12)
    assert "sensor.exposure_s" in load_camera_file(ROOT / "cameras" / "iphone5_back.toml").assumed


@pytest.mark.parametrize("rot", [0, 90, 180, 270])
def test_storage_rotation_matches_rotating_the_pixels(rot, rng):
    """Projecting with the stored camera equals projecting with the native one and turning
    the pixel coordinates: principal point, focal lengths and tangential distortion turn."""
    W, H = 640, 480
    native = Camera(W, H, 500.0, 520.0, 300.2, 250.7, np.array([-0.12, 0.03, 0.004, -0.002, 0.001]),
                    rolling_axis="rows")
    st = stored_camera(native, rot)
    P = np.column_stack([rng.uniform(-0.5, 0.5, 200), rng.uniform(-0.4, 0.4, 200), rng.uniform(1.0, 2.0, 200)])
    uv, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), native.K, native.dist)
    u, vv = uv.reshape(-1, 2).T
    # The same ray in the stored camera's frame, and the native pixel turned clockwise.
    X, Y, Z = P.T
    turned = {0: ((X, Y, Z), (u, vv)), 90: ((-Y, X, Z), (H - 1 - vv, u)),
              180: ((-X, -Y, Z), (W - 1 - u, H - 1 - vv)), 270: ((Y, -X, Z), (vv, W - 1 - u))}[rot]
    Ps = np.column_stack(turned[0])
    uv2, _ = cv2.projectPoints(Ps, np.zeros(3), np.zeros(3), st.K, st.dist)
    assert np.allclose(uv2.reshape(-1, 2), np.column_stack(turned[1]), atol=1e-9)
    quarter = rot in (90, 270)
    assert (st.width, st.height) == ((H, W) if quarter else (W, H))
    assert st.rolling_axis == ("columns" if quarter else "rows")


def _camera_file(tmp_path, text, name="cam.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


GOOD = """schema = 1
name = "test_cam"
[sensor]
width = 400
height = 300
focal_length_m = 4.0e-3
pixel_pitch_m = 2.0e-6
exposure_s = 1e-4
row_time_s = 2e-5
[storage]
rotation_deg = 270
"""


def test_focal_length_in_metres_and_rotation(tmp_path):
    cf = load_camera_file(_camera_file(tmp_path, GOOD))
    assert cf.native.fx == pytest.approx(2000.0)
    assert (cf.camera.width, cf.camera.height, cf.camera.rolling_axis) == (300, 400, "columns")
    assert load_camera_file(_camera_file(tmp_path, GOOD), rotation_deg=0).camera.width == 400


@pytest.mark.parametrize("edit,key", [
    (("rotation_deg = 270", "rotation_deg = 45"), "storage.rotation_deg"),
    (("width = 400", "width = 4"), "sensor.width"),
    (("exposure_s = 1e-4", "exposure_s = -1"), "sensor.exposure_s"),
    (("row_time_s = 2e-5\n", ""), "sensor.row_time_s"),
    (("focal_length_m = 4.0e-3", "focal_length_m = 1.0e-6"), "sensor.focal_length_m"),
    (("pixel_pitch_m = 2.0e-6", "pixel_pitch_m = 2.0"), "sensor.pixel_pitch_m"),
    (("[storage]", "[storage]\nrotaton_deg = 90"), "storage.rotaton_deg"),
    (("height = 300", "height = 300\nprincipal_point_px = [900.0, 10.0]"), "sensor.principal_point_px"),
])
def test_bad_camera_files_name_file_and_key(tmp_path, edit, key):
    p = _camera_file(tmp_path, GOOD.replace(*edit))
    with pytest.raises(v.ConfigError) as e:
        load_camera_file(p)
    assert key in str(e.value) and "cam.toml" in str(e.value)


def test_scene_references_a_camera_by_name_and_overrides_it(tmp_path, scene_copy):
    text = scene_copy.read_text()
    start = text.index("[camera]\n")
    end = text.index("[camera.pose]")
    cam_tbl = '[camera]\nmodel = "lumia_1020"\nexposure_s = 3.0e-5\n\n'
    scene_copy.write_text(text[:start] + cam_tbl + text[end:])
    sc = v.load_scene(scene_copy)
    lumia = load_camera_file(ROOT / "cameras" / "lumia_1020.toml").camera
    assert sc.camera.exposure_s == 3.0e-5
    assert (sc.camera.width, sc.camera.height, sc.camera.fx, sc.camera.rolling_axis) == \
        (lumia.width, lumia.height, lumia.fx, "columns")
    # A path works too (relative to the scene file), and so does another storage rotation.
    (tmp_path / "cameras").mkdir()
    (tmp_path / "cameras" / "c.toml").write_text(GOOD)
    scene_copy.write_text(text[:start] + '[camera]\nmodel = "../cameras/c.toml"\nstorage_rotation_deg = 0\n\n'
                          + text[end:])
    c = v.load_scene(scene_copy).camera
    assert (c.width, c.height, c.rolling_axis) == (400, 300, "rows")


@pytest.mark.parametrize("tbl,words", [
    ('model = "lumia_1021"\n', "lumia_1020"),                  # did-you-mean on a shipped name
    ('model = "missing.toml"\n', "file not found"),
    ('model = "lumia_1020"\nstorage_rotation_deg = 30\n', "storage_rotation_deg"),
    ('storage_rotation_deg = 90\n', "camera.model"),
    ('model = "lumia_1020"\nfocal_lenght_px = 3.0\n', "focal_lenght_px"),
])
def test_bad_camera_model_keys(scene_copy, tbl, words):
    text = scene_copy.read_text()
    start, end = text.index("[camera]\n"), text.index("[camera.pose]")
    scene_copy.write_text(text[:start] + "[camera]\n" + tbl + "\n" + text[end:])
    with pytest.raises(v.VlpSimError) as e:
        v.load_scene(scene_copy)
    assert words in str(e.value)


def test_luxapose_scenes_load():
    for name, n_leds, height in (("luxapose_test_rig", 5, 2.46), ("luxapose_chandelier", 4, 10.97)):
        sc = v.load_scene(name)
        assert len(sc.leds) == n_leds and all(led.position_m[2] == height for led in sc.leds)
        assert (sc.camera.width, sc.camera.height, sc.camera.rolling_axis) == (4352, 7712, "columns")
        freqs = [led.profile.frequency_hz for led in sc.leds]
        assert len(set(freqs)) == len(freqs)
    rig = v.load_scene("luxapose_test_rig")
    assert sorted(led.profile.frequency_hz for led in rig.leds) == [2000, 2500, 3000, 3500, 4000]
    ch = v.load_scene("luxapose_chandelier")
    # The balcony camera (~11 m from the axis, 2.13 m below the lamps) is inside the room.
    ch.check_pose(v.Pose.from_degrees(-10.97, 1.0, 8.84, 0.0))


def _jpeg_with_orientation(img: np.ndarray, orientation: int) -> bytes:
    """A JPEG with a minimal EXIF APP1 segment holding only the Orientation tag (0x0112)."""
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    data = buf.tobytes()
    tiff = b"II*\x00" + struct.pack("<I", 8) + struct.pack("<H", 1) + \
        struct.pack("<HHII", 0x0112, 3, 1, orientation) + struct.pack("<I", 0)
    app1 = b"Exif\x00\x00" + tiff
    return data[:2] + b"\xff\xe1" + struct.pack(">H", len(app1) + 2) + app1 + data[2:]


@pytest.mark.parametrize("orientation,shape,corner", [
    (1, (40, 60), (0, 0)), (3, (40, 60), (39, 59)), (6, (60, 40), (0, 39)), (8, (60, 40), (59, 0))])
def test_read_image_honours_exif_orientation(tmp_path, orientation, shape, corner):
    """A phone's photo comes back upright: EXIF 6 (turn 90 deg clockwise) makes a 60 x 40
    landscape JPEG a 40 x 60 portrait one, its top-left corner moving to the top right."""
    img = np.full((40, 60, 3), 20, np.uint8)
    img[:8, :8] = 250                      # a bright top-left corner marks the orientation
    p = tmp_path / "phone.jpg"
    p.write_bytes(_jpeg_with_orientation(img, orientation))
    out = read_image(p)
    assert out.shape[:2] == shape and out.dtype == np.uint8 and out.ndim == 3
    assert out[corner][0] > 200


def test_read_image_keeps_16_bit_grey(tmp_path):
    img = (np.arange(30 * 50, dtype=np.uint16).reshape(30, 50) * 40)
    p = tmp_path / "f.png"
    cv2.imwrite(str(p), img)
    out = read_image(p)
    assert out.dtype == np.uint16 and out.shape == (30, 50) and np.array_equal(out, img)
