"""Camera model: intrinsics, pose and projection (OpenCV convention, docs/design.md section 3).

Frames
------
World: x, y horizontal, z up. Camera: X_c = image right, Y_c = image down,
Z_c = optical axis. A level camera with yaw ``phi`` looks straight up with
X_c = (cos phi, sin phi, 0), Y_c = (-sin phi, cos phi, 0), Z_c = (0, 0, 1).

Tilt composes on top of yaw::

    R_world_from_camera = Rz(yaw) @ Rx(roll) @ Ry(pitch)

so that roll turns the camera about its own X_c axis and pitch about its Y_c
axis, and the direction of gravity seen by the camera (``R.T @ [0, 0, -1]``)
depends on roll and pitch only: an IMU's roll and pitch de-rotate the rays
without knowing the yaw.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from .motion import Motion
from .optics import Optics


def rot_x(a: float) -> np.ndarray:
    """Rotation about x by ``a`` radians."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    """Rotation about y by ``a`` radians."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    """Rotation about z by ``a`` radians."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def tilt_matrix(roll_rad: float, pitch_rad: float) -> np.ndarray:
    """The tilt part of the pose, ``Rx(roll) @ Ry(pitch)``."""
    return rot_x(roll_rad) @ rot_y(pitch_rad)


@dataclass(frozen=True)
class Pose:
    """Camera pose in the world frame.

    Parameters
    ----------
    position_m : (3,) array
        Camera centre (m).
    yaw_rad : float
        Rotation about +z, counter-clockwise from world +x to X_c (rad).
    roll_rad, pitch_rad : float
        Tilt about the camera's X_c and Y_c axes (rad); zero for a level camera.
    """

    position_m: np.ndarray
    yaw_rad: float = 0.0
    roll_rad: float = 0.0
    pitch_rad: float = 0.0

    def __post_init__(self):
        p = np.asarray(self.position_m, dtype=float).reshape(3)
        if not np.all(np.isfinite(p)):
            raise ValueError(f"pose position must be finite, got {p}")
        for name in ("yaw_rad", "roll_rad", "pitch_rad"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"pose {name} must be finite")
        object.__setattr__(self, "position_m", p)

    @classmethod
    def from_degrees(cls, x: float, y: float, z: float, yaw_deg: float,
                     roll_deg: float = 0.0, pitch_deg: float = 0.0) -> "Pose":
        """Build a pose from metres and degrees (the units of the CLI and configs)."""
        return cls(np.array([x, y, z], float), math.radians(yaw_deg),
                   math.radians(roll_deg), math.radians(pitch_deg))

    @property
    def R_world_from_camera(self) -> np.ndarray:
        """3x3 rotation whose columns are X_c, Y_c, Z_c in world coordinates."""
        return rot_z(self.yaw_rad) @ tilt_matrix(self.roll_rad, self.pitch_rad)

    @property
    def yaw_deg(self) -> float:
        return math.degrees(self.yaw_rad)

    @property
    def roll_deg(self) -> float:
        return math.degrees(self.roll_rad)

    @property
    def pitch_deg(self) -> float:
        return math.degrees(self.pitch_rad)

    def rvec_tvec(self) -> tuple[np.ndarray, np.ndarray]:
        """OpenCV extrinsics (world -> camera) as ``(rvec, tvec)``."""
        R_cw = self.R_world_from_camera.T
        rvec, _ = cv2.Rodrigues(R_cw)
        tvec = -R_cw @ self.position_m
        return rvec.reshape(3), tvec.reshape(3)


@dataclass(frozen=True)
class Camera:
    """Pinhole camera with Brown-Conrady distortion and a rolling shutter.

    Parameters
    ----------
    width, height : int
        Sensor size (px).
    fx, fy : float
        Focal lengths (px).
    cx, cy : float
        Principal point (px), OpenCV convention (pixel (0,0) centred at (0,0)).
    dist : (5,) array
        Distortion (k1, k2, p1, p2, k3), as ``cv2.projectPoints`` takes it.
    exposure_s : float
        Exposure time of each row (s).
    row_time_s : float
        Delay between the starts of consecutive rows (s).
    frame_start_s : float
        Start of row 0's exposure (s).
    rolling_axis : {"rows", "columns"}
        Readout direction: "rows" means row r starts at ``frame_start + r * row_time``.
    optics : Optics
        Lens effects applied to each basis image (default: an ideal lens).
    motion : Motion
        Velocities of the camera during the frame (default: still).
    focal_length_m : float or None
        Focal length in metres when the scene gives it (needed for defocus).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))
    exposure_s: float = 5e-5
    row_time_s: float = 2e-5
    frame_start_s: float = 0.0
    rolling_axis: str = "rows"
    optics: Optics = field(default_factory=Optics)
    motion: Motion = field(default_factory=Motion)
    focal_length_m: float | None = None

    def __post_init__(self):
        object.__setattr__(self, "dist", np.asarray(self.dist, float).reshape(5))

    @property
    def key(self) -> tuple:
        """Hashable summary of the geometry and timing (for caches)."""
        return (self.width, self.height, self.fx, self.fy, self.cx, self.cy, tuple(self.dist), self.exposure_s,
                self.row_time_s, self.frame_start_s, self.rolling_axis)

    @property
    def reference_time_s(self) -> float:
        """Time of the pose (s): the centre of the exposure of the middle readout line."""
        return self.frame_start_s + 0.5 * (self.n_lines - 1) * self.row_time_s + 0.5 * self.exposure_s

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix (px)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0.0))

    @property
    def n_lines(self) -> int:
        """Number of readout lines along the rolling axis."""
        return self.height if self.rolling_axis == "rows" else self.width

    def line_start_times(self) -> np.ndarray:
        """Start of the exposure of each readout line (s)."""
        return self.frame_start_s + np.arange(self.n_lines) * self.row_time_s

    def replace(self, **kw) -> "Camera":
        """A copy with some fields changed."""
        from dataclasses import replace
        return replace(self, **kw)

    def project(self, points_world: np.ndarray, pose: Pose) -> np.ndarray:
        """Project world points to pixels with ``cv2.projectPoints``.

        Parameters
        ----------
        points_world : (N, 3) array
            Points (m).
        pose : Pose
            Camera pose.

        Returns
        -------
        (N, 2) array
            Pixel coordinates (u, v) (px).
        """
        pts = np.asarray(points_world, float).reshape(-1, 3)
        rvec, tvec = pose.rvec_tvec()
        uv, _ = cv2.projectPoints(pts, rvec, tvec, self.K, self.dist)
        return uv.reshape(-1, 2)

    def to_camera(self, points_world: np.ndarray, pose: Pose) -> np.ndarray:
        """World points in camera coordinates (m), (N, 3)."""
        pts = np.asarray(points_world, float).reshape(-1, 3)
        return (pts - pose.position_m) @ pose.R_world_from_camera

    def normalized(self, pixels: np.ndarray) -> np.ndarray:
        """Undistorted normalised image coordinates (x_n, y_n) of pixels, (N, 2).

        With distortion, OpenCV's iterative inversion starts Newton's method on the
        Brown-Conrady model (the one ``cv2.projectPoints`` applies), which then
        reproduces the pixels to about 1e-9 px, also in strongly distorted corners
        where the plain fixed-point iteration does not converge.
        """
        px = np.asarray(pixels, float).reshape(-1, 2)
        if not self.has_distortion:
            return np.stack([(px[:, 0] - self.cx) / self.fx, (px[:, 1] - self.cy) / self.fy], axis=1)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-10)
        q = cv2.undistortPoints(px.reshape(-1, 1, 2), self.K, self.dist, None, None, None, crit).reshape(-1, 2)
        target = np.stack([(px[:, 0] - self.cx) / self.fx, (px[:, 1] - self.cy) / self.fy], axis=1)
        k1, k2, p1, p2, k3 = self.dist
        for _ in range(8):
            x, y = q[:, 0], q[:, 1]
            r2 = x * x + y * y
            rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            drad = 2 * (k1 + r2 * (2 * k2 + 3 * k3 * r2))  # d rad / d(r2) times 2
            fx = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) - target[:, 0]
            fy = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y - target[:, 1]
            a = rad + x * x * drad + 2 * p1 * y + 6 * p2 * x
            b = x * y * drad + 2 * p1 * x + 2 * p2 * y
            c = x * y * drad + 2 * p1 * x + 2 * p2 * y
            d = rad + y * y * drad + 6 * p1 * y + 2 * p2 * x
            det = a * d - b * c
            det = np.where(np.abs(det) < 1e-12, 1e-12, det)
            dx = (d * fx - b * fy) / det
            dy = (a * fy - c * fx) / det
            q = q - np.stack([dx, dy], axis=1)
            if max(np.abs(dx).max(initial=0), np.abs(dy).max(initial=0)) < 1e-13:
                break
        return q

    def distort_normalized(self, q: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) of undistorted normalised points (N, 2): the forward lens model."""
        q = np.asarray(q, float).reshape(-1, 2)
        pts = np.concatenate([q, np.ones((len(q), 1))], axis=1)
        uv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), self.K, self.dist)
        return uv.reshape(-1, 2)

    def field_limit_q2(self) -> float:
        """Largest ``x_n**2 + y_n**2`` that the frame sees (from its border), with a 10 % margin.

        Points further out are outside the field of view even where a strong
        distortion polynomial would fold them back into the frame.
        """
        W, H = self.width, self.height
        u = np.linspace(-0.5, W - 0.5, 65)
        v = np.linspace(-0.5, H - 0.5, 49)
        border = np.concatenate([np.stack([u, np.full_like(u, -0.5)], 1), np.stack([u, np.full_like(u, H - 0.5)], 1),
                                 np.stack([np.full_like(v, -0.5), v], 1), np.stack([np.full_like(v, W - 0.5), v], 1)])
        q = self.normalized(border)
        return float(1.21 * np.max(np.sum(q * q, axis=1)))
