"""Real cameras as files: a sensor's facts and how its images are stored (docs/design.md section 12).

A camera file (``cameras/*.toml``) describes a real camera the way its maker
and a calibration give it: the *native* sensor (size, focal length, principal
point, distortion, row time, exposure, which way it reads out) and how the
images it writes are *stored* relative to that sensor (``[storage]
rotation_deg``: a phone held upright stores a landscape sensor's pixels as a
portrait image, so the sensor's readout lines become image columns).

:func:`load_camera_file` turns those facts into the :class:`~vlp_sim.sim.camera.Camera`
of the *stored* image, the array that :func:`vlp_sim.io.read_image` returns
(EXIF orientation applied) and that detection and the solver work on: its
width and height, principal point, focal lengths, tangential distortion and
rolling axis follow from the rotation. A scene names the file with
``[camera] model = "lumia_1020"`` (:func:`vlp_sim.sim.scene.parse_camera`);
the scene's other ``[camera]`` keys then override the stored camera.

File format (units: px, m, s)::

    schema = 1
    name = "lumia_1020"
    description = "..."
    assumed = ["sensor.principal_point_px"]   # keys that are assumptions, not facts

    [sensor]                    # the native sensor, as read out
    width = 7712                # px
    height = 4352               # px
    focal_length_px = 5620.0    # or focal_length_m with pixel_pitch_m
    principal_point_px = [3855.5, 2175.5]   # default: the centre
    dist = [0, 0, 0, 0, 0]      # k1, k2, p1, p2, k3 (OpenCV), in the native frame
    exposure_s = 6.0e-5
    row_time_s = 2.1035e-5      # start-to-start delay of consecutive readout lines
    rolling_axis = "rows"       # what a native readout line is (default rows)

    [storage]
    rotation_deg = 90           # stored image = native image turned clockwise by this

    [optics]                    # optional: the lens (keys of a scene's [camera.optics])
    psf_sigma_px = 1.0

    [imaging]                   # optional: the sensor's response and the phone's
    cfa = "RGGB"                # processing (keys of a scene's [sensor] table)
    tone_curve = "srgb"
    jpeg_quality = 93

A scene naming the file gets its ``[optics]`` as the camera's optics and its
``[imaging]`` as the defaults of the scene's ``[sensor]`` table (whose keys
override them). Both describe the camera itself, so they live here: a
profile measured on one camera's photos serves every scene it shoots.

Only the direction of the readout lines is modelled, not which end of the image
is read first: that changes the stripes' phase, never their period.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import Section, load_toml
from .camera import Camera
from .optics import parse_optics
from .sensor import SensorParams, load_sensor

__all__ = ["CameraFile", "load_camera_file", "stored_camera", "ROTATIONS"]

#: Storage rotations a camera file may give (deg, clockwise as the image is viewed).
ROTATIONS = (0, 90, 180, 270)

#: Sensor sizes outside this range (px) are refused as typing errors.
_MIN_SIDE, _MAX_SIDE = 8, 20000


@dataclass(frozen=True)
class CameraFile:
    """A camera file, loaded.

    Attributes
    ----------
    name, description : str
        From the file.
    native : Camera
        The sensor as read out (``rolling_axis`` as the file gives it).
    rotation_deg : int
        Clockwise rotation from the native to the stored image (deg).
    camera : Camera
        The camera of the stored image (what locate receives).
    path : Path
        The file.
    assumed : tuple of str
        Keys the file marks as assumptions.
    imaging : SensorParams or None
        The ``[imaging]`` table (sensor response and processing), the base of a
        scene's ``[sensor]`` table; None when the file has none.
    """

    name: str
    description: str
    native: Camera
    rotation_deg: int
    camera: Camera
    path: Path
    assumed: tuple = ()
    imaging: SensorParams | None = None


def stored_camera(native: Camera, rotation_deg: int) -> Camera:
    """The camera of images stored turned ``rotation_deg`` clockwise from the sensor.

    A native pixel ``(u, v)`` of a ``W x H`` sensor lands at ``(H - 1 - v, u)``
    after 90 deg, ``(W - 1 - u, H - 1 - v)`` after 180 deg and ``(v, W - 1 - u)``
    after 270 deg (OpenCV pixel centres, docs/design.md section 3). The principal
    point moves the same way; a quarter turn swaps the focal lengths and the
    rolling axis; the radial distortion is unchanged and the tangential terms
    turn with the image (90 deg: ``p1' = p2, p2' = -p1``).

    Parameters
    ----------
    native : Camera
        The sensor as read out.
    rotation_deg : {0, 90, 180, 270}
        Clockwise rotation (deg).

    Returns
    -------
    Camera
    """
    if rotation_deg not in ROTATIONS:
        raise ValueError(f"rotation_deg must be one of {ROTATIONS}, got {rotation_deg!r}")
    W, H = native.width, native.height
    cx, cy = native.cx, native.cy
    k1, k2, p1, p2, k3 = (float(v) for v in native.dist)
    n1, n2 = 0.0 - p1, 0.0 - p2     # (not -p, which turns 0.0 into -0.0)
    swap = {"rows": "columns", "columns": "rows"}
    if rotation_deg == 0:
        return native
    if rotation_deg == 90:
        return native.replace(width=H, height=W, fx=native.fy, fy=native.fx, cx=H - 1 - cy, cy=cx,
                              dist=np.array([k1, k2, p2, n1, k3]), rolling_axis=swap[native.rolling_axis])
    if rotation_deg == 180:
        return native.replace(cx=W - 1 - cx, cy=H - 1 - cy, dist=np.array([k1, k2, n1, n2, k3]))
    return native.replace(width=H, height=W, fx=native.fy, fy=native.fx, cx=cy, cy=W - 1 - cx,
                          dist=np.array([k1, k2, n2, p1, k3]), rolling_axis=swap[native.rolling_axis])


def _parse_sensor(sec: Section) -> Camera:
    """The ``[sensor]`` table of a camera file: the native camera."""
    W = sec.integer("width", min=_MIN_SIDE, max=_MAX_SIDE)
    H = sec.integer("height", min=_MIN_SIDE, max=_MAX_SIDE)
    if sec.has("focal_length_px"):
        if sec.has("focal_length_m"):
            raise sec.error("focal_length_px", "give focal_length_px or focal_length_m (with pixel_pitch_m), "
                            "not both")
        fpx = sec.number("focal_length_px", min=1.0, max=1e6)
    else:
        f_m = sec.number("focal_length_m", min=0.0, min_exclusive=True, max=1.0)
        pitch = sec.number("pixel_pitch_m", min=0.0, min_exclusive=True, max=1e-3)
        fpx = f_m / pitch
        if not 1.0 <= fpx <= 1e6:
            raise sec.error("focal_length_m", f"focal_length_m / pixel_pitch_m = {fpx:g} px is outside "
                            "[1, 1e6] px: are both in metres?")
    cx, cy = sec.vector("principal_point_px", 2, [(W - 1) / 2.0, (H - 1) / 2.0])
    if not (-0.5 <= cx <= W - 0.5 and -0.5 <= cy <= H - 0.5):
        raise sec.error("principal_point_px", f"({cx:g}, {cy:g}) px lies outside the {W} x {H} sensor")
    dist = sec.vector("dist", 5, [0.0] * 5, min=-100.0, max=100.0)
    exposure = sec.number("exposure_s", min=0.0, min_exclusive=True, max=1.0)
    row_time = sec.number("row_time_s", min=0.0, min_exclusive=True, max=1.0)
    axis = sec.string("rolling_axis", "rows", choices=["rows", "columns"])
    sec.finish()
    return Camera(W, H, fpx, fpx, cx, cy, np.array(dist), exposure, row_time, 0.0, axis)


def load_camera_file(path: str | Path, rotation_deg: int | None = None) -> CameraFile:
    """Load and validate a camera file.

    Parameters
    ----------
    path : str or Path
        A camera file (``cameras/*.toml``).
    rotation_deg : {0, 90, 180, 270}, optional
        Storage rotation to use instead of the file's (deg, clockwise): for photos
        of the same camera stored another way.

    Returns
    -------
    CameraFile

    Raises
    ------
    ConfigError
        Naming the file and key of the first problem.
    """
    path = Path(path)
    root = Section(load_toml(path), path)
    root.integer("schema", 1, min=1, max=1)
    name = root.string("name", path.stem)
    desc = root.string("description", "")
    assumed = root.raw("assumed", [])
    if not isinstance(assumed, list) or not all(isinstance(a, str) for a in assumed):
        raise root.error("assumed", "expected an array of dotted key names")
    native = _parse_sensor(root.section("sensor"))
    # The lens's optics are rotationally symmetric (Gaussian PSF, bloom, glare,
    # vignetting), so they hold for the stored image as for the native one.
    os_ = root.section("optics", optional=True)
    native = native.replace(optics=parse_optics(os_, width=native.width, height=native.height, focal_length_m=None))
    os_.finish()
    present = root.has("imaging")
    ims = root.section("imaging", optional=True)
    imaging = load_sensor(ims) if present else None
    st = root.section("storage", optional=True)
    rot = st.integer("rotation_deg", 0)
    if rot not in ROTATIONS:
        raise st.error("rotation_deg", f"expected one of {', '.join(map(str, ROTATIONS))} (deg, clockwise), "
                       f"got {rot}")
    st.finish()
    root.finish()
    if rotation_deg is not None:
        rot = int(rotation_deg)
    return CameraFile(name, desc, native, rot, stored_camera(native, rot), path, tuple(assumed), imaging)
