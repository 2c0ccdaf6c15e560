"""Camera motion during a frame: each readout line sees the pose at its own time (docs/design.md section 18).

A moving camera is described by its pose at the frame's reference time
``t_ref`` (the centre of the exposure of the middle readout line) and constant
velocities: the centre moves as ``C(t) = C + v (t - t_ref)`` (``v`` in the
world frame, m/s) and the camera turns about its own axes at ``omega``
(X_c, Y_c, Z_c, rad/s): ``R(t) = R exp([omega]_x (t - t_ref))``. Line r
integrates light over ``[t_r, t_r + T_exp]``; the renderer samples that window
(``exposure_samples`` instants, or enough that the image moves under a quarter
pixel between them).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import Section


@dataclass(frozen=True)
class Motion:
    """Constant linear (world, m/s) and angular (camera axes, rad/s) velocity of the camera."""

    velocity_m_s: tuple = (0.0, 0.0, 0.0)
    angular_velocity_rad_s: tuple = (0.0, 0.0, 0.0)
    exposure_samples: int = 0

    @property
    def still(self) -> bool:
        return not any(self.velocity_m_s) and not any(self.angular_velocity_rad_s)

    def poses(self, position_m: np.ndarray, R_wc: np.ndarray, dt_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centres (N, 3) m and rotations world-from-camera (N, 3, 3) at offsets ``dt_s`` (s) from t_ref."""
        dt = np.atleast_1d(np.asarray(dt_s, float))
        C = np.asarray(position_m, float)[None, :] + dt[:, None] * np.asarray(self.velocity_m_s, float)[None, :]
        w = np.asarray(self.angular_velocity_rad_s, float)
        speed = float(np.linalg.norm(w))
        if speed == 0.0:
            return C, np.broadcast_to(R_wc, (dt.size, 3, 3)).copy()
        k = w / speed
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        ang = speed * dt
        s, c = np.sin(ang)[:, None, None], np.cos(ang)[:, None, None]
        E = np.eye(3)[None] + s * K[None] + (1.0 - c) * (K @ K)[None]
        return C, np.asarray(R_wc, float)[None] @ E

    def image_speed_px_s(self, focal_px: float, depth_m: float, half_diag_px: float) -> float:
        """Upper bound of how fast an image point moves (px/s) for a scene at ``depth_m``."""
        w = np.asarray(self.angular_velocity_rad_s, float)
        v = float(np.linalg.norm(self.velocity_m_s))
        rot = math.hypot(w[0], w[1]) * focal_px * (1.0 + (half_diag_px / focal_px) ** 2) + abs(w[2]) * half_diag_px
        return rot + v / max(depth_m, 1e-3) * (focal_px + half_diag_px)

    def to_dict(self) -> dict:
        return {"velocity_m_s": list(self.velocity_m_s),
                "angular_velocity_deg_s": [math.degrees(x) for x in self.angular_velocity_rad_s],
                "exposure_samples": self.exposure_samples, "reference_time": "centre of the middle line's exposure"}


def parse_motion(sec: Section, base: Motion | None = None) -> Motion:
    """Read a ``[camera.motion]`` table (every key optional, defaults from ``base``).

    Keys: ``velocity_m_s`` ([vx, vy, vz] m/s, world frame, |v| <= 100 m/s);
    ``angular_velocity_deg_s`` ([wx, wy, wz] deg/s about the camera's X_c, Y_c,
    Z_c, each within +-3600 deg/s); ``exposure_samples`` (instants per exposure,
    0 = automatic, at most 64).
    """
    b = base or Motion()
    v = sec.vector("velocity_m_s", 3, list(b.velocity_m_s), min=-100.0, max=100.0)
    w = sec.vector("angular_velocity_deg_s", 3, [math.degrees(x) for x in b.angular_velocity_rad_s],
                   min=-3600.0, max=3600.0)
    n = sec.integer("exposure_samples", b.exposure_samples, min=0, max=64)
    return Motion(tuple(v), tuple(math.radians(x) for x in w), n)


__all__ = ["Motion", "parse_motion"]
