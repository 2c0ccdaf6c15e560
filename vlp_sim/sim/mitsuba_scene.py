"""The Mitsuba side of a scene: the room, luminaires and occluders as a Mitsuba dict, and the camera as a sensor.

This module is the one place that knows Mitsuba's camera frame (+x = image
left, +y = image up) and its film coordinates (pixel i covers [i, i + 1));
everything outside it uses the OpenCV convention of :mod:`vlp_sim.sim.camera`.

Every luminaire's face is a triangle mesh built here (its shape) with a
uniform emitter of the real face's flux. Mitsuba supplies the room's
reflections (and the reference path's whole images); the fast path takes the
face as the camera sees it, profile and angular pattern included, from
:mod:`vlp_sim.sim.raster`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import VlpSimError
from .camera import Camera, Pose
from .luminaire import face_area_m2, face_mesh, flux_radiance
from .scene import Led, Scene


def _matrix(R: np.ndarray, t: np.ndarray, scale=(1.0, 1.0, 1.0)) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = R @ np.diag(scale)
    M[:3, 3] = t
    return M


_FLIP_X = np.diag([1.0, -1.0, -1.0])  # turns a +z-facing primitive to face -z

#: How far below its face (m) the one switchable emitter of the reflection scene sits:
#: in front of the face's own (dark) copy in the merged mesh, so nothing shadows it.
SLOT_OFFSET_M = 1e-3


def led_to_world(position_m, radius_m: float) -> np.ndarray:
    """4 x 4 transform (m) of a downward-facing luminaire disc of ``radius_m`` centred at ``position_m``."""
    r = float(radius_m)
    return _matrix(_FLIP_X, np.asarray(position_m, float), (r, r, 1.0))


#: Segments of a face's outline in scenes of up to ``FINE_MESH_MAX`` luminaires (whose
#: reference renders show the faces) and in larger ones (whose faces only light the room).
FINE_SEGMENTS, COARSE_SEGMENTS, FINE_MESH_MAX = 64, 16, 64


def led_mesh(led: Led, segments: int = FINE_SEGMENTS) -> tuple:
    """``(vertices (V, 3) m, faces (F, 3))`` of one luminaire's face, facing down."""
    A, B = led.half_sizes_m
    V, F, _ = face_mesh(led.luminaire, led.position_m, A, B, segments)
    return V.astype(np.float32), F


def emitter_radiance(led: Led, segments: int = FINE_SEGMENTS) -> float:
    """Radiance of the uniform Lambertian emitter that stands for the face in Mitsuba (fully on).

    Mitsuba 3.9's area emitters are uniform (a ``mesh_attribute`` radiance is
    seen by camera rays but not by next-event estimation, which then misses the
    light), so the face emits the mean of its profile, times its angular
    pattern's flux factor, times the true face's area over the polygon's: the
    same flux as the real face (:func:`vlp_sim.sim.luminaire.flux_radiance`).
    """
    A, B = led.half_sizes_m
    V, F = led_mesh(led, segments)
    a = V[F[:, 1]] - V[F[:, 0]]
    b = V[F[:, 2]] - V[F[:, 0]]
    poly = 0.5 * float(np.abs(np.cross(a, b)[:, 2]).sum())
    scale = face_area_m2(led.luminaire, A, B) / poly if poly > 0 else 1.0
    return flux_radiance(led.luminaire, led.radiance, A, B) * scale


@dataclass
class LuminaireMeshes:
    """Each luminaire's face as a triangle mesh (coarser outlines in large scenes).

    Attributes
    ----------
    meshes : list of (vertices (V, 3) float32, faces (F, 3) uint32)
    radiance : list of float
        Radiance of each one's uniform emitter, fully on.
    slot_radiance : list of float
        The same for the full-detail mesh the slot emitter takes.
    slot_vertices, slot_faces : int
        The largest single luminaire mesh at full detail (the budget of the switchable slot).
    merged : bool
        Whether the "vis" scene holds every face in one mesh (scenes of more than
        ``FINE_MESH_MAX`` luminaires; see :func:`mitsuba_scene_dict`).
    """

    meshes: list
    radiance: list
    slot_vertices: int
    slot_faces: int
    slot_radiance: list
    merged: bool = False


def luminaire_meshes(leds) -> LuminaireMeshes:
    """Every luminaire's face mesh and emitter radiance."""
    seg = FINE_SEGMENTS if len(leds) <= FINE_MESH_MAX else COARSE_SEGMENTS
    meshes, rad, slot_rad = [], [], []
    max_v = max_f = 0
    for led in leds:
        meshes.append(led_mesh(led, seg))
        rad.append(emitter_radiance(led, seg))
        slot_rad.append(rad[-1] if seg == FINE_SEGMENTS else emitter_radiance(led, FINE_SEGMENTS))
        Vf, Ff = led_mesh(led, FINE_SEGMENTS)
        max_v, max_f = max(max_v, len(Vf)), max(max_f, len(Ff))
    return LuminaireMeshes(meshes, rad, max_v, max_f, slot_rad, len(leds) > FINE_MESH_MAX)


def merged_arrays(meshes: LuminaireMeshes) -> tuple:
    """Every face in one mesh: ``(vertices (V, 3) m, faces (F, 3), texcoords (V, 2))``.

    Luminaire k's vertices all carry the texture coordinate of texel k of a
    ``2 x N`` radiance bitmap (both rows alike: Mitsuba's least size), so one
    emitter gives each face its own radiance, seen alike by camera rays and by
    next-event estimation (which evaluates the emitter at the sampled point's
    texture coordinates).
    """
    n = len(meshes.meshes)
    V = np.concatenate([v for v, _ in meshes.meshes]).astype(np.float32)
    offsets = np.cumsum([0] + [len(v) for v, _ in meshes.meshes[:-1]])
    F = np.concatenate([f + o for (_, f), o in zip(meshes.meshes, offsets)]).astype(np.uint32)
    owner = np.repeat(np.arange(n), [len(v) for v, _ in meshes.meshes])
    uv = np.stack([(owner + 0.5) / n, np.full(len(owner), 0.5)], axis=1).astype(np.float32)
    return V, F, uv


def slot_arrays(led: Led, n_vertices: int, n_faces: int) -> tuple:
    """One luminaire's mesh padded to the slot's budget (extra triangles degenerate), just below its face."""
    V, F = led_mesh(led, FINE_SEGMENTS)
    Vs = np.zeros((n_vertices, 3), np.float32)
    Vs[:len(V)] = V - np.array([0.0, 0.0, SLOT_OFFSET_M], np.float32)
    Vs[len(V):] = Vs[0]
    Fs = np.zeros((n_faces, 3), np.uint32)
    Fs[:len(F)] = F
    return Vs, Fs


def _mesh(mi, name: str, V, F, bsdf, emitter=None, uv=None):
    props = mi.Properties()
    props["bsdf"] = bsdf
    if emitter is not None:
        props["emitter"] = emitter
    mesh = mi.Mesh(name, len(V), len(F), props=props, has_vertex_normals=False, has_vertex_texcoords=uv is not None)
    mp = mi.traverse(mesh)
    mp["vertex_positions"] = type(mp["vertex_positions"])(np.asarray(V, np.float32).ravel())
    mp["faces"] = type(mp["faces"])(np.asarray(F, np.uint32).ravel())
    if uv is not None:
        mp["vertex_texcoords"] = type(mp["vertex_texcoords"])(np.asarray(uv, np.float32).ravel())
    mp.update()
    return mesh


def mitsuba_scene_dict(scene: Scene, kind: str = "vis", meshes: LuminaireMeshes | None = None) -> dict:
    """The Mitsuba scene (no sensor) as a dict for ``mi.load_dict``.

    Two kinds:

    - ``"vis"``: luminaire k's face is the mesh ``lum_<k>`` with a uniform emitter
      (switched by ``lum_<k>.emitter.radiance.value``); in scenes of more than
      ``FINE_MESH_MAX`` luminaires all faces are the one mesh ``lums`` whose
      emitter's radiance is the ``2 x N`` bitmap ``lums.emitter.radiance.data``
      (texel k: luminaire k, :func:`merged_arrays`). Dr.Jit traces every live
      emitter, shape and BSDF at each virtual call, so hundreds of them made
      every render in the process (the "hid" scene's too) cost ~10x the few
      that one mesh costs. The ceiling
      (``ceiling``) carries the ambient light's emitter in a lit room. For the
      ambient basis (luminaires out of view at their mean output) and the
      reference path (any state).
    - ``"hid"``: no face but one switchable emitter ``slot`` (moved onto the
      luminaire being rendered, just below its face) lights the room, the ceiling
      a plain reflector: the reflection basis of one luminaire. Mitsuba's
      ``hide_emitters`` ends camera paths on any emitting shape, so nothing else
      here emits; and with one emitter whatever the building, a render costs the
      same in a 400-luminaire hall as in a two-LED rig. The other faces' dark
      absorption (second order, in dim reflections) is left out of this basis.

    Occluder i is ``occ_<i>``.
    """
    import mitsuba as mi

    meshes = meshes or luminaire_meshes(scene.leds)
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
    if kind == "vis" and scene.ambient_radiance > 0:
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
    off = {"type": "area", "radiance": {"type": "uniform", "value": 0.0}}
    if kind == "vis" and meshes.merged:
        V, F, uv = merged_arrays(meshes)
        tex = {"type": "bitmap", "data": mi.TensorXf(np.zeros((2, len(meshes.meshes), 1), np.float32)),
               "filter_type": "nearest", "wrap_mode": "clamp", "raw": True}
        d["lums"] = _mesh(mi, "lums", V, F, mi.load_dict(diffuse(0.0)),
                          mi.load_dict({"type": "area", "radiance": tex}), uv)
    elif kind == "vis":
        for k, (V, F) in enumerate(meshes.meshes):
            d[f"lum_{k}"] = _mesh(mi, f"lum_{k}", V, F, mi.load_dict(diffuse(0.0)), mi.load_dict(off))
    else:
        Vs, Fs = slot_arrays(scene.leds[0], meshes.slot_vertices, meshes.slot_faces)
        d["slot"] = _mesh(mi, "slot", Vs, Fs, mi.load_dict(diffuse(0.0)), mi.load_dict(off))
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


__all__ = ["led_to_world", "led_mesh", "LuminaireMeshes", "luminaire_meshes", "slot_arrays", "SLOT_OFFSET_M",
           "emitter_radiance", "merged_arrays", "mitsuba_scene_dict", "mitsuba_sensor"]
