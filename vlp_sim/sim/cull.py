"""Which luminaires can reach the frame, and their windows (docs/design.md section 19).

The cost of a pose grows with what is in view, not with the building: only a
luminaire whose image (blurred by the optics, moved by the camera's motion)
comes within ``cull_margin_px`` of the frame gets a basis and a window. The
rest keep lighting the room at their mean output (in the ambient basis). A
luminaire that occluders hide entirely (no ray from the camera to any of a
spread of points on its face gets through) gets no basis either, and is
labelled not visible with that reason.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .camera import Camera, Pose
from .luminaire import face_samples_world
from .raster import camera_field_limit, face_bbox_px, segment_blocked


@dataclass
class Visibility:
    """What the camera can see of one luminaire at a pose.

    Attributes
    ----------
    in_view : bool
        Whether the luminaire gets a basis (its image can reach the frame).
    reason : str or None
        Why not: "behind the camera", "outside the frame", "beyond the lens's field"
        or "occluded by occluders[i]".
    bbox : (u0, v0, u1, v1) or None
        Box (px) of the face's image, over the frame's readout under motion.
    occluded_fraction : float
        Share of the face's sample points hidden by occluders.
    window : (x0, y0, x1, y1) or None
        The pixels its direct image is rendered in (in view only).
    defocus_px : float
        Diameter of its defocus disc (px).
    """

    in_view: bool
    reason: str | None = None
    bbox: tuple | None = None
    occluded_fraction: float = 0.0
    window: tuple | None = None
    defocus_px: float = 0.0


def motion_poses(camera: Camera, pose: Pose, exposure_s: float | None = None) -> list[Pose]:
    """The poses at the start of the first and the end of the last line's exposure (or just ``pose``)."""
    if camera.motion.still:
        return [pose]
    T = camera.exposure_s if exposure_s is None else exposure_s
    t_ref = camera.frame_start_s + 0.5 * (camera.n_lines - 1) * camera.row_time_s + 0.5 * T
    t = np.array([camera.frame_start_s, camera.frame_start_s + (camera.n_lines - 1) * camera.row_time_s + T,
                  t_ref])
    C, R = camera.motion.poses(pose.position_m, pose.R_world_from_camera, t - t_ref)
    out = []
    for c, r in zip(C, R):
        out.append(pose_from_matrix(c, r))
    return out


def pose_from_matrix(C: np.ndarray, R: np.ndarray) -> Pose:
    """A Pose with the given centre and world-from-camera rotation (yaw, roll, pitch recovered)."""
    # R = Rz(yaw) Rx(roll) Ry(pitch): R[2, 1] = sin(roll); R[2, 0] = -cos(roll) sin(pitch), R[2, 2] = cos(roll) cos(pitch)
    roll = math.asin(max(-1.0, min(1.0, R[2, 1])))
    pitch = math.atan2(-R[2, 0], R[2, 2])
    yaw = math.atan2(-R[0, 1], R[1, 1])
    return Pose(np.asarray(C, float), yaw, roll, pitch)


def visibility(scene, leds, camera: Camera, pose: Pose, exposure_s: float | None = None) -> list[Visibility]:
    """:class:`Visibility` of every luminaire (slot by slot), with windows for those in view."""
    rs = scene.render
    W, H = camera.width, camera.height
    poses = motion_poses(camera, pose, exposure_s)
    out = []
    P = np.array([led.position_m for led in leds], float)
    ext = np.array([led.extent_m for led in leds], float)
    # Cheap first pass on the centres: depth and a generous angular test.
    pc = camera.to_camera(P, pose)
    depth = pc[:, 2]
    q2_lim = camera_field_limit(camera)
    speed_px = 0.0
    if not camera.motion.still:
        T = camera.exposure_s if exposure_s is None else exposure_s
        frame_time = (camera.n_lines - 1) * camera.row_time_s + T
        speed_px = camera.motion.image_speed_px_s(camera.fx, max(float(np.median(np.abs(depth))), 0.1),
                                                  0.5 * math.hypot(W, H)) * frame_time
    slack = (rs.cull_margin_px + camera.optics.psf_radius_px(64.0) + speed_px) / camera.fx
    with np.errstate(divide="ignore", invalid="ignore"):
        q = pc[:, :2] / depth[:, None]
        rq = ext / np.maximum(depth, 1e-9)
    qlim = math.sqrt(q2_lim)
    candidate = (depth > ext + 1e-3) & (np.hypot(q[:, 0], q[:, 1]) - rq - slack < qlim)
    for k, led in enumerate(leds):
        if depth[k] <= 1e-6:
            out.append(Visibility(False, "behind the camera"))
            continue
        if not candidate[k]:
            out.append(Visibility(False, "outside the frame" if depth[k] > ext[k] else "behind the camera"))
            continue
        boxes = [face_bbox_px(led, camera, p) for p in poses]
        if any(b is None for b in boxes):
            out.append(Visibility(False, "beyond the lens's field"))
            continue
        bb = (min(b[0] for b in boxes), min(b[1] for b in boxes), max(b[2] for b in boxes), max(b[3] for b in boxes))
        d_px = camera.optics.defocus_diameter_px(depth[k], camera.focal_length_m, camera.fx)
        blur = camera.optics.psf_radius_px(d_px)
        m = rs.cull_margin_px + blur
        if bb[2] < -0.5 - m or bb[0] > W - 0.5 + m or bb[3] < -0.5 - m or bb[1] > H - 0.5 + m:
            out.append(Visibility(False, "outside the frame", bb))
            continue
        frac, who = 0.0, None
        if scene.occluders:
            A, B = led.half_sizes_m
            pts = face_samples_world(led.luminaire, led.position_m, A, B)
            C = pose.position_m
            blocked_by = np.zeros(len(pts), int) - 1
            for i, occ in enumerate(scene.occluders):
                hit = segment_blocked(C, pts - C, np.ones(len(pts)) * (1 - 1e-9), [occ])
                blocked_by[(blocked_by < 0) & hit] = i
            frac = float(np.mean(blocked_by >= 0))
            if frac >= 1.0:
                who = int(np.bincount(blocked_by).argmax())
                out.append(Visibility(False, f"occluded by occluders[{who}]", bb, 1.0))
                continue
        margin = rs.window_margin_px + blur
        x0, y0 = max(int(math.floor(bb[0] - margin)), 0), max(int(math.floor(bb[1] - margin)), 0)
        x1, y1 = min(int(math.ceil(bb[2] + margin)) + 1, W), min(int(math.ceil(bb[3] + margin)) + 1, H)
        win = (x0, y0, x1, y1) if (x1 > x0 and y1 > y0) else None
        out.append(Visibility(True, None, bb, frac, win, d_px))
    return out


__all__ = ["Visibility", "visibility", "motion_poses", "pose_from_matrix"]
