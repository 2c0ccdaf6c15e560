"""The Mitsuba side of a scene: the room, luminaires and occluders as a Mitsuba dict, and the camera as a sensor.

This module is the one place that knows Mitsuba's camera frame (+x = image
left, +y = image up) and its film coordinates (pixel i covers [i, i + 1));
everything outside it uses the OpenCV convention of :mod:`vlp_sim.sim.camera`.

Luminaire k (its slot in ``Scene.leds``) is the shape ``lum_<k>``: a Mitsuba
``disk`` or ``rectangle`` where the shape is one, otherwise a mesh built here
(ring, superellipse). Its area emitter is uniform and Lambertian with the flux
of the real face (:func:`vlp_sim.sim.luminaire.flux_radiance`): Mitsuba supplies
the room's reflections; the face as the camera sees it comes from
:mod:`vlp_sim.sim.raster`.
"""
from __future__ import annotations

import math

import numpy as np

from ..errors import VlpSimError
from .camera import Camera, Pose
from .luminaire import face_mesh, flux_radiance
from .scene import Led, Scene


def _matrix(R: np.ndarray, t: np.ndarray, scale=(1.0, 1.0, 1.0)) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = R @ np.diag(scale)
    M[:3, 3] = t
    return M


_FLIP_X = np.diag([1.0, -1.0, -1.0])  # turns a +z-facing primitive to face -z


def led_to_world(position_m, radius_m: float) -> np.ndarray:
    """4 x 4 transform (m) of a downward-facing luminaire disc of ``radius_m`` centred at ``position_m``."""
    r = float(radius_m)
    return _matrix(_FLIP_X, np.asarray(position_m, float), (r, r, 1.0))


def luminaire_to_world(led: Led) -> np.ndarray:
    """4 x 4 transform of a Mitsuba disk (radius 1) or rectangle ([-1, 1]^2) onto the LED's face, facing down."""
    A, B = led.half_sizes_m
    yaw = led.luminaire.yaw_rad
    c, s = math.cos(yaw), math.sin(yaw)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return _matrix(Rz @ _FLIP_X, np.asarray(led.position_m, float), (A, B, 1.0))


def uses_mesh(led: Led) -> bool:
    """Whether the luminaire's face is a mesh (ring, superellipse) rather than a Mitsuba primitive."""
    return led.luminaire.shape in ("ring", "superellipse")


def emitter_radiance(led: Led) -> float:
    """Radiance of the uniform Lambertian emitter that stands for the face in Mitsuba (fully on)."""
    A, B = led.half_sizes_m
    return flux_radiance(led.luminaire, led.radiance, A, B)


def _mesh(mi, dr, name: str, led: Led, bsdf, emitter):
    A, B = led.half_sizes_m
    verts, faces = face_mesh(led.luminaire, led.position_m, A, B)
    props = mi.Properties()
    props["bsdf"] = bsdf
    props["emitter"] = emitter
    mesh = mi.Mesh(name, len(verts), len(faces), props=props, has_vertex_normals=False, has_vertex_texcoords=False)
    mp = mi.traverse(mesh)
    mp["vertex_positions"] = dr.ravel(mi.Point3f(verts.T.astype(np.float32)))
    mp["faces"] = dr.ravel(mi.Vector3u(faces.T))
    mp.update()
    return mesh


def mesh_vertices(led: Led) -> np.ndarray:
    """The (V, 3) vertices of a mesh luminaire at its current position (m)."""
    A, B = led.half_sizes_m
    return face_mesh(led.luminaire, led.position_m, A, B)[0]


def mitsuba_scene_dict(scene: Scene, with_ambient: bool = True) -> dict:
    """The Mitsuba scene (no sensor) as a dict for ``mi.load_dict``.

    Luminaire k is ``lum_<k>``; occluder i is ``occ_<i>``. With ``with_ambient``
    and a lit room, the ceiling (``ceiling``) carries the ambient light's emitter,
    a dim diffuse panel. Without it the ceiling is a plain reflector: Mitsuba's
    ``hide_emitters`` ends camera paths on any emitting shape, and the reflections
    of a luminaire on the ceiling must not end there.
    """
    import drjit as dr
    import mitsuba as mi

    T = mi.ScalarTransform4f
    r = scene.room
    hx, hy, hz = r.half_x, r.half_y, r.height

    def diffuse(v):
        return {"type": "diffuse", "reflectance": {"type": "uniform", "value": float(v)}}

    d = {"type": "scene", "integrator": {"type": "path", "max_depth": scene.render.max_depth}}
    d["floor"] = {"type": "rectangle", "to_world": T(_matrix(np.eye(3), [0, 0, 0], (hx, hy, 1))),
                  "bsdf": diffuse(r.floor_reflectance)}
    ceiling = {"type": "rectangle", "to_world": T(_matrix(_FLIP_X, [0, 0, hz], (hx, hy, 1))),
               "bsdf": diffuse(r.ceiling_reflectance)}
    if with_ambient and scene.ambient_radiance > 0:
        ceiling["emitter"] = {"type": "area",
                              "radiance": {"type": "uniform", "value": float(scene.ambient_radiance)}}
    d["ceiling"] = ceiling
    # Walls: rectangles whose +z normal is turned to point into the room.
    for name, normal, centre, (a, b) in (
        ("wall_px", np.array([-1.0, 0, 0]), [hx, 0, hz / 2], (hy, hz / 2)),
        ("wall_nx", np.array([1.0, 0, 0]), [-hx, 0, hz / 2], (hy, hz / 2)),
        ("wall_py", np.array([0, -1.0, 0]), [0, hy, hz / 2], (hx, hz / 2)),
        ("wall_ny", np.array([0, 1.0, 0]), [0, -hy, hz / 2], (hx, hz / 2)),
    ):
        z_axis = normal
        x_axis = np.array([0, 0, 1.0])
        y_axis = np.cross(z_axis, x_axis)
        R = np.stack([x_axis, y_axis, z_axis], axis=1)
        ext = (hz / 2, a, 1.0)
        d[name] = {"type": "rectangle", "to_world": T(_matrix(R, centre, ext)), "bsdf": diffuse(r.wall_reflectance)}
    for i, occ in enumerate(scene.occluders):
        if occ.kind == "box":
            d[f"occ_{i}"] = {"type": "cube", "to_world": T(_matrix(np.eye(3), occ.center_m,
                                                                   0.5 * np.asarray(occ.size_m))),
                             "bsdf": diffuse(occ.reflectance)}
        else:
            c = np.asarray(occ.center_m, float)
            h = 0.5 * occ.size_m[2]
            d[f"occ_{i}"] = {"type": "cylinder", "p0": (c - [0, 0, h]).tolist(), "p1": (c + [0, 0, h]).tolist(),
                             "radius": 0.5 * occ.size_m[0], "bsdf": diffuse(occ.reflectance)}
    for k, led in enumerate(scene.leds):
        emitter = {"type": "area", "radiance": {"type": "uniform", "value": float(emitter_radiance(led))}}
        if uses_mesh(led):
            d[f"lum_{k}"] = _mesh(mi, dr, f"lum_{k}", led, mi.load_dict(diffuse(0.0)), mi.load_dict(emitter))
        else:
            d[f"lum_{k}"] = {"type": "disk" if led.luminaire.shape == "disc" else "rectangle",
                             "to_world": T(luminaire_to_world(led)), "bsdf": diffuse(0.0), "emitter": emitter}
    return d


def mitsuba_sensor(camera: Camera, pose: Pose, crop: tuple | None = None, scale: int = 1):
    """A Mitsuba perspective sensor that images like ``camera`` at ``pose`` (pinhole part).

    Parameters
    ----------
    camera : Camera
        Intrinsics; ``fx`` must equal ``fy``. Its distortion is ignored (this is the
        pinhole image).
    pose : Pose
        Camera pose.
    crop : (x0, y0, w, h), optional
        Window of the (scaled) film to render (px).
    scale : int
        Render the film ``scale`` times smaller than the sensor; ``width`` and
        ``height`` should be multiples of it.
    """
    import mitsuba as mi

    if abs(camera.fx - camera.fy) > 1e-9 * camera.fx:
        raise VlpSimError("rendering needs square pixels (fx == fy)")
    W, H = camera.width // scale, camera.height // scale
    s = camera.width / W  # exact reduction along x
    fx = camera.fx / s
    fov_x = 2.0 * math.degrees(math.atan(0.5 * W / fx))
    # OpenCV pixel centres sit at Mitsuba film coordinates + 0.5; at reduced scale a
    # full-resolution pixel centre u maps to (u + 0.5) / s on the small film.
    cx_film = (camera.cx + 0.5) / s
    cy_film = (camera.cy + 0.5) / (camera.height / H)
    R = pose.R_world_from_camera
    M = np.eye(4)
    M[:3, 0] = -R[:, 0]   # Mitsuba +x = image left
    M[:3, 1] = -R[:, 1]   # Mitsuba +y = image up
    M[:3, 2] = R[:, 2]
    M[:3, 3] = pose.position_m
    film = {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"},
            "pixel_format": "luminance", "component_format": "float32"}
    if crop is not None:
        x0, y0, w, h = (int(v) for v in crop)
        film.update(crop_offset_x=x0, crop_offset_y=y0, crop_width=w, crop_height=h)
    return mi.load_dict({
        "type": "perspective", "fov": fov_x, "fov_axis": "x",
        # Mitsuba measures the offset in its own frame (+x image left, +y image up).
        "principal_point_offset_x": -(cx_film - W / 2.0) / W,
        "principal_point_offset_y": -(cy_film - H / 2.0) / H,
        "near_clip": 1e-3, "far_clip": 1000.0,
        "to_world": mi.ScalarTransform4f(M),
        "sampler": {"type": "independent"},
        "film": film,
    })


__all__ = ["led_to_world", "luminaire_to_world", "uses_mesh", "emitter_radiance", "mesh_vertices",
           "mitsuba_scene_dict", "mitsuba_sensor"]
