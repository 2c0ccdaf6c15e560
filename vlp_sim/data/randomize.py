"""Domain randomisation of a dataset: realism parameters drawn per pose over stated ranges.

A dataset config's ``[randomize]`` table gives, for each realism parameter it
randomises, a closed range ``[low, high]``; every pose of the plan draws one
value of each, uniformly (log-uniformly for ``brightness``), from its own
stream of the root seed (:func:`vlp_sim.seeds.plan_rng` purpose 3), so frame
``i``'s bytes still depend only on the config and the seed. A key left out keeps
the scene's value. What is drawn:

- luminaire (each LED of the pose the same): ``diameter_scale`` (factor on the
  scene's ``diameter_m``); ``peak_sigma``, ``peak_exponent``, ``edge_level``
  (given any of them, the face becomes ``profile = "peaked"``: a bright core
  falling off towards the rim, :class:`vlp_sim.sim.luminaire.Luminaire`);
  ``color_jitter`` (relative spread of each of the light's R, G, B gains);
- optics: ``psf_sigma_px`` (px), ``glare_fraction``, ``glare_sigma_px`` (px),
  ``bloom_fraction``, ``bloom_sigma_px`` (px) (:mod:`vlp_sim.sim.optics`);
- sensor: ``brightness`` (factor on the signal of a fully-on LED: values above 1
  saturate the core, applied as ``reference_radiance / brightness``),
  ``read_noise_e`` (electrons), ``jpeg_quality`` (integers, 1-100; needs a colour
  or grey 8-bit output), ``white_balance_jitter`` (relative spread of each
  white-balance gain).

Drawn per pose (a pose's bases depend on the luminaire and the optics), the
values go into every frame's labels under ``randomize``. Why per pose and not
per frame: a new luminaire or lens needs new bases, which is the cost of a
pose; a pose's ``frames_per_pose`` frames still differ in PWM phase, exposure
(``[frame] exposure_s``) and noise.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass


from ..config import Section
from ..seeds import plan_rng

__all__ = ["Randomization", "RandomDraw", "parse_randomization", "draw_randomization", "apply_randomization",
           "RANDOMIZE_STREAM"]

#: Purpose key of the randomisation draws in :func:`vlp_sim.seeds.plan_rng` (1: poses, 2: exposures).
RANDOMIZE_STREAM = 3

# key: (min, max, units, description). Bounds are those of the scene keys the draw
# replaces (docs/config_reference.md), so a drawn value is one a scene file could hold.
_RANGES = {
    "diameter_scale": (0.05, 20.0, "", "factor on every LED's diameter_m"),
    "peak_sigma": (0.005, 10.0, "", "peaked profile: core width in units of the face's half size"),
    "peak_exponent": (0.2, 8.0, "", "peaked profile: exponent of the fall-off (2 Gaussian, 1 exponential)"),
    "edge_level": (0.0, 1.0, "", "peaked profile: radiance at the rim relative to the centre"),
    "color_jitter": (0.0, 0.9, "", "relative spread of each of the light's R, G, B gains (uniform +-)"),
    "psf_sigma_px": (0.0, 50.0, "px", "Gaussian lens blur sigma"),
    "glare_fraction": (0.0, 0.99, "", "share of the light spread into the wide glare halo"),
    "glare_sigma_px": (0.0, 2000.0, "px", "glare halo sigma"),
    "bloom_fraction": (0.0, 0.99, "", "share of the light spread into the bloom halo"),
    "bloom_sigma_px": (0.0, 2000.0, "px", "bloom halo sigma"),
    "brightness": (1e-3, 1e3, "", "factor on a fully-on LED's signal (log-uniform; > 1 saturates the core)"),
    "read_noise_e": (0.0, 1e5, "electrons", "read noise sigma"),
    "jpeg_quality": (1, 100, "", "JPEG quality (integers; needs 8-bit colour or grey output)"),
    "white_balance_jitter": (0.0, 0.9, "", "relative spread of each white-balance gain (uniform +-)"),
}
_PEAKED = ("peak_sigma", "peak_exponent", "edge_level")


@dataclass(frozen=True)
class Randomization:
    """The ``[randomize]`` ranges: ``ranges[key] = (low, high)``; a key absent keeps the scene's value."""

    ranges: dict = dataclasses.field(default_factory=dict)

    @property
    def any(self) -> bool:
        return bool(self.ranges)

    def to_dict(self) -> dict:
        return {k: list(self.ranges[k]) for k in _RANGES if k in self.ranges}


@dataclass(frozen=True)
class RandomDraw:
    """One pose's drawn values (``values[key]``, only the keys of the config's ranges)."""

    values: dict

    def to_dict(self) -> dict:
        def plain(k, v):
            if isinstance(v, tuple):
                return [float(x) for x in v]
            return int(v) if k == "jpeg_quality" else float(v)

        return {k: plain(k, v) for k, v in self.values.items()}


def parse_randomization(sec: Section) -> Randomization:
    """Read a ``[randomize]`` table: each key a range ``[low, high]`` (see the module docstring)."""
    ranges = {}
    for key, (lo, hi, units, doc) in _RANGES.items():
        r = sec.range(key, None, min=lo, max=hi, doc=f"{doc}; drawn per pose (unset: the scene's value)",
                      units=units)
        if r is None:
            continue
        if key == "jpeg_quality" and not all(float(v).is_integer() for v in r):
            raise sec.error(key, f"expected whole numbers (JPEG quality 1-100), got {list(r)}")
        if key == "brightness" and r[0] <= 0:
            raise sec.error(key, f"expected positive factors, got {list(r)}")
        ranges[key] = (float(r[0]), float(r[1]))
    sec.finish()
    return Randomization(ranges)


def draw_randomization(rnd: Randomization, seed: int, pose_index: int) -> RandomDraw:
    """The values of pose ``pose_index``: a function of the ranges, the root seed and the index only.

    Every key takes one uniform number from the stream in a fixed order, given or
    not, so that randomising one more parameter does not change the others' draws.
    """
    rng = plan_rng(seed, RANDOMIZE_STREAM, pose_index)
    u = rng.random(len(_RANGES))
    jit = rng.random(6)  # colour (3) and white-balance (3) jitters
    values = {}
    for k, key in enumerate(_RANGES):
        if key not in rnd.ranges:
            continue
        lo, hi = rnd.ranges[key]
        if key == "brightness":
            v = math.exp(math.log(lo) + u[k] * (math.log(hi) - math.log(lo)))
        elif key == "jpeg_quality":
            v = int(min(hi, math.floor(lo + u[k] * (hi - lo + 1))))
        else:
            v = lo + u[k] * (hi - lo)
        values[key] = v
    if "color_jitter" in values:
        values["color_gains"] = tuple(float(x) for x in 1.0 + values["color_jitter"] * (2 * jit[:3] - 1))
    if "white_balance_jitter" in values:
        values["white_balance_gains"] = tuple(float(x) for x in 1.0 + values["white_balance_jitter"] * (2 * jit[3:] - 1))
    return RandomDraw(values)


def apply_randomization(draw: RandomDraw, scene, leds: tuple, camera):
    """The scene, luminaires (slot by slot) and camera of one pose with ``draw`` applied.

    Parameters
    ----------
    draw : RandomDraw
        From :func:`draw_randomization`.
    scene : Scene
        The config's scene (its sensor is the one replaced).
    leds : tuple of Led
        The pose's luminaires (IDs and positions already drawn).
    camera : Camera
        The pose's camera as built (its optics are the ones replaced).

    Returns
    -------
    (Scene, tuple of Led, Camera)
        The scene carries the new luminaires, camera and sensor, so a renderer
        built on it renders exactly what the labels say.
    """
    v = draw.values
    if not v:
        return scene, leds, camera

    def new_led(led):
        lum = led.luminaire
        kw = {}
        if any(k in v for k in _PEAKED):
            kw["profile"] = "peaked"
            for k in _PEAKED:
                if k in v:
                    kw[k] = float(v[k])
        if "color_gains" in v:
            kw["color_rgb"] = tuple(float(c * g) for c, g in zip(lum.color_rgb, v["color_gains"]))
        out = dataclasses.replace(led, luminaire=dataclasses.replace(lum, **kw)) if kw else led
        if "diameter_scale" in v:
            size = lum.size_m
            out = dataclasses.replace(out, diameter_m=led.diameter_m * v["diameter_scale"])
            if size is not None:
                out = dataclasses.replace(out, luminaire=dataclasses.replace(
                    out.luminaire, size_m=tuple(s * v["diameter_scale"] for s in size)))
        return out

    leds = tuple(new_led(led) for led in leds)
    okw = {k: float(v[k]) for k in ("psf_sigma_px", "glare_fraction", "glare_sigma_px", "bloom_fraction",
                                     "bloom_sigma_px") if k in v}
    if okw:
        camera = camera.replace(optics=dataclasses.replace(camera.optics, **okw))
    s = scene.sensor
    skw = {}
    if "brightness" in v:
        skw["reference_radiance"] = s.reference_radiance / v["brightness"]
    if "read_noise_e" in v:
        skw["read_noise_e"] = float(v["read_noise_e"])
    if "jpeg_quality" in v:
        skw["jpeg_quality"] = int(v["jpeg_quality"])
    if "white_balance_gains" in v:
        skw["white_balance_rgb"] = tuple(float(w * g) for w, g in zip(s.white_balance_rgb, v["white_balance_gains"]))
    sensor = dataclasses.replace(s, **skw) if skw else s
    # The scene's own LEDs get the same luminaires (slot order is the scene's), so the
    # renderer's meshes and reflections match the faces that are rasterised.
    base_leds = tuple(dataclasses.replace(b, diameter_m=n.diameter_m, luminaire=n.luminaire)
                      for b, n in zip(scene.leds, leds))
    return scene.replace(leds=base_leds, camera=camera, sensor=sensor), leds, camera
