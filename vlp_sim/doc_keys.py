"""The reference of every configuration key, generated from the parsers themselves.

``python -m vlp_sim.doc_keys > docs/config_reference.md``

Every key of a scene, LED profile, dataset or experiment file is read through a
typed getter of :class:`vlp_sim.config.Section` (``number``, ``integer``,
``string``, ``vector``, ``range``, ``resource``, ...), which states the key's
type, default and bounds. While this module runs, the getters tell
:data:`vlp_sim.config.KEY_LISTENERS` of each key they read; the parsers are run
on every shipped file and on the :data:`PROBES` below (small files that reach
the branches no shipped file takes), and the table is written from what they
read. A key added to a parser therefore appears here by itself, with the type,
default and bounds its getter gives; ``tests/test_doc_keys.py`` fails when the
committed reference differs from a fresh one. Keys that a getter reads but no
run reached are still listed (found in the source), marked as such.

Descriptions and units: a getter's optional ``doc=`` and ``units=`` keywords
win; else :data:`DESCRIPTIONS` (keyed by parser function and key); units
otherwise follow the key's suffix (``_m``, ``_s``, ``_hz``, ``_deg``, ``_px``,
``_e``). A parser that takes a ``base`` argument reads an override: its keys
default to the values of ``base`` (a dataset's ``[camera]`` to the scene's).

This module sits on top of the package (it runs every loader), beside the CLI.

Length: most of it is data, the :data:`DESCRIPTIONS` of keys whose getters carry
no ``doc=`` and the :data:`PROBES` that reach every parser branch; each grows
with the keys it documents, and split across modules they would only be harder
to keep next to the runner that reads them.
"""
from __future__ import annotations

import ast
import math
import re
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from .config import KEY_LISTENERS, Section

#: File kinds, in the order the reference lists them: title, loader, what the file is.
KINDS = {
    "scene": ("Scene files (`scenes/*.toml`)", "a room, its luminaires, the camera and its sensor"),
    "codebook": ("LED profile files (`led_profiles/*.toml`)", "LED-IDs and their drives (a codebook)"),
    "dataset": ("Dataset configs (`experiments/*.toml`, `kind = \"dataset\"`)",
                "what `vlp-sim dataset` renders: a scene, overrides, pose sampling, IDs, exposure, as-built errors"),
    "experiment": ("Experiment configs (`experiments/*.toml`, `kind = \"experiment\"`)",
                   "a dataset plan plus how its frames are located and summarised (`vlp-sim experiment`); "
                   "every key of a dataset config, and the keys below"),
    "camera": ("Camera files (`cameras/*.toml`)",
               "a real camera: its native sensor and how its images are stored (docs/design.md section 12); "
               "a scene's `[camera] model` names one"),
    "real_photos": ("Real-photo configs (`experiments/*.toml`, `kind = \"real_photos\"`)",
                    "photos to locate and what is known about them (`vlp-sim experiment`; docs/design.md "
                    "section 14)"),
    "sim_vs_real": ("Sim-vs-real configs (`experiments/*.toml`, `kind = \"sim_vs_real\"`)",
                    "photos to set beside renders of their scenes at the located poses (`vlp-sim experiment`; "
                    "docs/design.md section 22)"),
}

#: Extra files that reach branches the shipped files do not take (parsed, never rendered).
PROBES = {
    "scene": [
        # focal length in pixels instead of metres and pixel pitch
        ('name = "probe"\ncodebook = "paper_rig"\n[room]\nsize_m = [1.0, 1.0, 2.5]\n'
         '[camera]\nwidth = 64\nheight = 48\nfocal_length_px = 100.0\nexposure_s = 5e-5\nrow_time_s = 2e-5\n'
         '[[leds]]\nid = 1\nposition_m = [0.0, 0.0, 2.0]\n'),
        # a camera file turned another way
        ('name = "probe"\ncodebook = "paper_rig"\n[room]\nsize_m = [1.0, 1.0, 2.5]\n'
         '[camera]\nmodel = "iphone5_back"\nstorage_rotation_deg = 90\n'
         '[[leds]]\nid = 1\nposition_m = [0.0, 0.0, 2.0]\n'),
    ],
    "codebook": [
        'name = "probe"\n[[profile]]\nid = 1\nfrequency_hz = 2000.0\ncodeword = "1011"\n',
    ],
    "dataset": [
        ('kind = "dataset"\nscene = "paper_rig"\n[pose]\nmode = "list"\n'
         'poses = [[0.0, 0.0, 0.1, 0.0, 0.0, 0.0]]\n'),
        ('kind = "dataset"\nscene = "paper_rig"\n[leds]\ndiameter_m = 0.1\n'
         '[pose]\nmode = "grid"\nx_m = [0.0]\ny_m = [0.0]\nz_m = [0.1]\n'),
    ],
    "experiment": [],
    "camera": [
        # focal length in metres with a pixel pitch, no storage table
        ('[sensor]\nwidth = 640\nheight = 480\nfocal_length_m = 3e-3\npixel_pitch_m = 3e-6\nexposure_s = 5e-5\n'
         'row_time_s = 2e-5\n'),
    ],
    "real_photos": [],
    "sim_vs_real": [],
}

#: (parser function, key) or (parser function, "table.key") -> (description, units or None[, default text
#: [, range text]]). Units "" means dimensionless; the texts replace what the runs saw where a default or a
#: bound is computed (from the file or its scene) rather than a constant.
DESCRIPTIONS = {
    # -- scene files ---------------------------------------------------------------------
    ("load_scene", "schema"): ("file format version", ""),
    ("load_scene", "name"): ("scene name (default: the file's name without .toml)", None),
    ("load_scene", "description"): ("free text", None),
    ("load_scene", "assumed"): ("dotted keys whose values the source did not give (array of strings)", None),
    ("load_scene", "codebook"): ("LED profiles the luminaires' IDs refer to", None),
    ("load_scene", "room"): ("the box room", None),
    ("load_scene", "ambient"): ("light that is not an LED", None),
    ("parse_ambient", "radiance"): ("ambient radiance (scene units: an LED is 1)", ""),
    ("load_scene", "leds[].radiance"): ("radiance when on (scene units; the sensor is calibrated against 1)", ""),
    ("load_scene", "camera"): ("the camera (intrinsics, timing) and its default pose", None),
    ("load_scene", "pose"): ("the camera's default pose (`vlp-sim render` without --pose)", None),
    ("load_scene", "camera.pose.position_m"): ("camera centre (world frame)", "m"),
    ("load_scene", "leds[].position_m"): ("centre of the emitting disc (world frame)", "m"),
    ("load_scene", "yaw_deg"): ("yaw, counter-clockwise about +z from world +x to image right", "deg"),
    ("load_scene", "roll_deg"): ("roll about the camera's X axis", "deg"),
    ("load_scene", "pitch_deg"): ("pitch about the camera's Y axis", "deg"),
    ("load_scene", "leds"): ("one table per luminaire", None),
    ("load_scene", "id"): ("LED-ID (a profile of the codebook; unique in the scene)", ""),
    ("load_scene", "diameter_m"): ("diameter of the emitting disc", "m"),
    ("load_scene", "sensor"): ("the image sensor (noise, ADC)", None),
    ("load_scene", "render"): ("Mitsuba rendering settings", None),
    ("parse_room", "size_m"): ("room extent [x, y, z]; centred on the origin in x, y, floor at z = 0", "m"),
    ("parse_room", "floor_reflectance"): ("diffuse reflectance of the floor", ""),
    ("parse_room", "wall_reflectance"): ("diffuse reflectance of the walls", ""),
    ("parse_room", "ceiling_reflectance"): ("diffuse reflectance of the ceiling", ""),
    ("parse_camera", "width"): ("sensor width", "px", "required; with `model`: the camera file's"),
    ("parse_camera", "height"): ("sensor height", "px", "required; with `model`: the camera file's"),
    ("parse_camera", "focal_length_px"): ("focal length (instead of focal_length_m and pixel_pitch_m)", "px"),
    ("parse_camera", "focal_length_m"): ("focal length (with pixel_pitch_m)", "m",
                                         "required unless focal_length_px or `model` gives it"),
    ("parse_camera", "pixel_pitch_m"): ("pixel pitch (with focal_length_m)", "m", "required with focal_length_m"),
    ("parse_camera", "principal_point_px"): ("[cx, cy]; default the sensor centre ((W-1)/2, (H-1)/2)", "px"),
    ("parse_camera", "dist"): ("Brown-Conrady distortion k1, k2, p1, p2, k3 (OpenCV order)", "",
                               "`[0, 0, 0, 0, 0]`; with `model`: the camera file's"),
    ("parse_camera", "exposure_s"): ("exposure time of one line", "s", "required; with `model`: the camera file's"),
    ("parse_camera", "row_time_s"): ("time between the starts of two readout lines", "s", "required; with `model`: the camera file's"),
    ("parse_camera", "frame_start_s"): ("start of the first line's exposure", "s"),
    ("parse_camera", "rolling_axis"): ("whether readout lines are image rows or columns", None,
                                       "`\"rows\"`; with `model`: the camera file's"),
    ("parse_camera", "model"): ("a camera file (`cameras/`) whose stored-image camera the other keys override",
                                None, "unset"),
    ("parse_camera", "storage_rotation_deg"): ("replaces the camera file's [storage] rotation_deg: 0, 90, 180, 270",
                                               "deg", "the file's"),
    ("load_sensor", "adc_bits"): ("ADC resolution: 8, 10, 12, 14 or 16", "bits"),
    ("load_sensor", "full_well_e"): ("full-well capacity", "electrons"),
    ("load_sensor", "analog_gain"): ("gain before the ADC relative to the calibration's (ISO over the calibration "
                                     "ISO); the ADC clips at its top code", ""),
    ("load_sensor", "read_noise_e"): ("standard deviation of the Gaussian read noise", "electrons"),
    ("load_sensor", "reference_fill"): ("fraction of the full well a fully-on reference LED reaches", ""),
    ("load_sensor", "reference_radiance"): ("radiance of that reference LED (scene units)", ""),
    ("load_sensor", "reference_exposure_s"): ("exposure at which the calibration holds (unset: the camera's)", "s"),
    ("load_sensor", "gamma"): ("output gamma (1 = linear)", ""),
    ("load_sensor", "dark_current_e"): ("mean dark signal per frame", "electrons"),
    ("load_sensor", "shot_noise"): ("draw Poisson shot noise", None),
    ("load_sensor", "shot_noise_model"): ("exact: Poisson everywhere; hybrid: exact in LED windows and where "
                                          "skewed, moment-matched Gaussian elsewhere", None),
    ("parse_render", "variant"): ("preferred Mitsuba variant", None),
    ("parse_render", "spp_led"): ("samples per pixel inside LED windows", ""),
    ("parse_render", "spp_background"): ("samples per pixel of the reduced background render", ""),
    ("parse_render", "background_scale"): ("reduction factor of the background render (1 = full size)", ""),
    ("parse_render", "max_depth"): ("path length limit of Mitsuba's path integrator", ""),
    ("parse_render", "window_margin_px"): ("margin around each LED's image in its window", "px"),
    # -- LED profiles ---------------------------------------------------------------------
    ("load_codebook", "name"): ("codebook name (default: the file's name without .toml)", None),
    ("load_codebook", "description"): ("free text", None),
    ("load_codebook", "selection"): ("free-form notes on how the IDs were chosen (not read)", None),
    ("load_codebook", "profile"): ("one table per LED-ID", None),
    ("load_codebook", "id"): ("LED-ID (unique in the file)", ""),
    ("load_codebook", "frequency_hz"): ("PWM frequency, or the repetition rate of a codeword", "Hz"),
    ("load_codebook", "duty"): ("fraction of each period the LED is on", "", "required; 0.5 with a codeword",
                                "> 0 (>= 0 with a codeword), <= 1"),
    ("load_codebook", "codeword"): ("bits sent with Manchester coding (1 -> on-off, 0 -> off-on)", None),
    # -- dataset configs ----------------------------------------------------------------
    ("load_dataset_config", "schema"): ("file format version", ""),
    ("load_dataset_config", "kind"): ("\"dataset\" or \"experiment\" (which command the file is for)", None),
    ("load_dataset_config", "name"): ("dataset name (default: the file's name without .toml)", None),
    ("load_dataset_config", "description"): ("free text, copied into the dataset card", None),
    ("load_dataset_config", "scene"): ("the scene rendered", None),
    ("load_dataset_config", "seed"): ("root seed: every random draw derives from it", ""),
    ("load_dataset_config", "frames"): ("number of frames", "", "required in random mode; grid and list modes "
                                        "compute it (leave it out)"),
    ("load_dataset_config", "frames_per_pose"): ("frames rendered from one pose's bases (new phase, exposure, "
                                                 "noise each)", ""),
    ("load_dataset_config", "shard_size"): ("frames per shard (unit of work and resume); a multiple of "
                                            "frames_per_pose", "", "max(frames_per_pose, 8)"),
    ("load_dataset_config", "write_exr"): ("also write each frame's linear radiance as EXR", None),
    ("load_dataset_config", "camera"): ("overrides of the scene's [camera]", None),
    ("load_dataset_config", "sensor"): ("overrides of the scene's [sensor]", None),
    ("load_dataset_config", "render"): ("overrides of the scene's [render]", None),
    ("load_dataset_config", "leds"): ("which LED-IDs the scene's luminaires get", None),
    ("load_dataset_config", "codebook"): ("codebook to draw IDs from", None, "unset: the scene's IDs"),
    ("load_dataset_config", "assign"): ("scene: the scene's IDs; random: IDs drawn per pose from the codebook",
                                        None, "`\"random\"` with a codebook, else `\"scene\"`"),
    ("load_dataset_config", "diameter_m"): ("diameter of every luminaire", "m", "unset: the scene's"),
    ("load_dataset_config", "pose"): ("how camera poses are drawn", None),
    ("load_dataset_config", "mode"): ("random: uniform in the ranges; grid: every x, y, z listed; list: poses", None),
    ("load_dataset_config", "x_m"): ("camera x: [low, high] (random mode) or the grid's values (grid mode)", "m",
                                     "required (random, grid)", "inside the room"),
    ("load_dataset_config", "y_m"): ("camera y: [low, high] (random mode) or the grid's values (grid mode)", "m",
                                     "required (random, grid)", "inside the room"),
    ("load_dataset_config", "z_m"): ("camera height: [low, high] (random mode) or the grid's values (grid mode)",
                                     "m", "required (random, grid)", ">= 0, below the scene's lowest LED"),
    ("load_dataset_config", "yaw_deg"): ("camera yaw [low, high]", "deg"),
    ("load_dataset_config", "roll_deg"): ("camera roll [low, high]", "deg"),
    ("load_dataset_config", "pitch_deg"): ("camera pitch [low, high]", "deg"),
    ("load_dataset_config", "repeats"): ("poses drawn per grid point (grid mode)", ""),
    ("load_dataset_config", "poses"): ("mode list: [[x_m, y_m, z_m, yaw_deg, roll_deg, pitch_deg], ...]", None),
    ("load_dataset_config", "frame"): ("per-frame draws", None),
    ("load_dataset_config", "exposure_s"): ("exposure drawn per frame from [low, high]", "s",
                                            "the camera's exposure_s"),
    ("load_dataset_config", "perturb"): ("as-built errors drawn per pose", None),
    ("load_dataset_config", "randomize"): ("realism parameters drawn per pose from [low, high] ranges "
                                           "(domain randomisation; vlp_sim/data/randomize.py)", None),
    ("load_dataset_config", "card"): ("what the dataset card says of the data: licence, creator, date, split",
                                      None),
    ("load_dataset_config", "run"): ("where the work runs (the command line's --workers / --scheduler win)", None),
    ("load_dataset_config", "scheduler"): ("Dask scheduler address tcp://HOST:PORT (empty: local)", None),
    ("load_dataset_config", "workers"): ("local worker processes", ""),
    ("parse_perturbation", "led_position_m"): ("1-sigma LED survey error per axis", "m"),
    ("parse_perturbation", "tilt_deg"): ("1-sigma unknown camera tilt about each axis", "deg"),
    ("parse_perturbation", "focal_rel"): ("1-sigma relative focal-length error", ""),
    ("parse_perturbation", "principal_point_px"): ("1-sigma principal-point error per axis", "px"),
    # -- experiment configs ---------------------------------------------------------------
    ("load_experiment", "solvers"): ("solvers each frame is located with: paper, exact, exact+imu, pnp, auto "
                                     "(array of strings)", None),
    ("_experiment_model", "model"): ("LED-ID model: a file, a shipped name or \"frequency\" (the stripe-frequency decoder; default: the shipped model named after the scene's codebook)",
                                   None),
    ("load_experiment", "budget"): ("compute the geometric error budget of perturbed scenarios", None),
    ("load_experiment", "description"): ("free text", None),
    ("load_experiment", "scenarios"): ("scenarios run on the same poses (default: one, \"ideal\")", None),
    ("load_experiment", "name"): ("scenario name (letters, digits, _)", None),
    ("load_experiment", "perturb"): ("the scenario's as-built errors (overrides the top-level [perturb])", None),
    ("load_experiment", "sensor"): ("the scenario's sensor (overrides the dataset's)", None),
    ("load_experiment", "sweep"): ("one-axis-at-a-time sweep: replaces [pose] by a list of poses", None),
    ("load_sweep", "heights_m"): ("camera heights swept", "m"),
    ("load_sweep", "yaw_step_deg"): ("yaw step of the yaw sweep", "deg"),
    ("load_sweep", "tilts_deg"): ("tilt magnitudes swept (random direction)", "deg"),
    ("load_sweep", "per_value"): ("poses per swept value (half as many per yaw step)", ""),
    ("load_sweep", "base_height_m"): ("camera height of the yaw and tilt sweeps", "m"),
    # -- camera files ---------------------------------------------------------------------
    ("load_camera_file", "schema"): ("file format version", ""),
    ("load_camera_file", "name"): ("camera name (default: the file's name without .toml)", None),
    ("load_camera_file", "description"): ("free text", None),
    ("load_camera_file", "assumed"): ("dotted keys whose values the sources did not give (array of strings)", None),
    ("load_camera_file", "sensor"): ("the native sensor, as read out", None),
    ("load_camera_file", "storage"): ("how the images are stored relative to the sensor", None),
    ("load_camera_file", "optics"): ("the lens: the keys of a scene's [camera.optics] (a scene naming the file gets "
                                     "them as its camera's optics)", None),
    ("load_camera_file", "imaging"): ("the sensor's response and processing: the keys of a scene's [sensor] (a "
                                      "scene naming the file takes them as defaults its [sensor] overrides)", None),
    ("load_camera_file", "rotation_deg"): ("the stored image is the native one turned clockwise by this: 0, 90, "
                                           "180 or 270", "deg"),
    ("_parse_sensor", "width"): ("native sensor width", "px"),
    ("_parse_sensor", "height"): ("native sensor height", "px"),
    ("_parse_sensor", "focal_length_px"): ("focal length (instead of focal_length_m and pixel_pitch_m)", "px"),
    ("_parse_sensor", "focal_length_m"): ("focal length (with pixel_pitch_m)", "m"),
    ("_parse_sensor", "pixel_pitch_m"): ("pixel pitch (with focal_length_m)", "m"),
    ("_parse_sensor", "principal_point_px"): ("[cx, cy] on the native sensor", "px",
                                              "the centre ((W-1)/2, (H-1)/2)"),
    ("_parse_sensor", "dist"): ("Brown-Conrady k1, k2, p1, p2, k3 in the native frame (OpenCV order)", ""),
    ("_parse_sensor", "exposure_s"): ("exposure time of one line", "s"),
    ("_parse_sensor", "row_time_s"): ("time between the starts of two readout lines", "s"),
    ("_parse_sensor", "rolling_axis"): ("what a native readout line is", None),
    # -- real-photo configs ---------------------------------------------------------------
    # open_photo_config reads the root keys that real-photo and sim-vs-real configs share
    ("open_photo_config", "kind"): ("`\"real_photos\"` or `\"sim_vs_real\"`: what the file is", None),
    ("open_photo_config", "name"): ("report name (default: the file's name without .toml)", None),
    ("open_photo_config", "description"): ("free text", None),
    ("open_photo_config", "photo_root"): ("folder the photos' paths start from (relative to this file); "
                                          "$VLP_SIM_REALDATA replaces it when set", None),
    ("load_real_photos", "match_radius_px"): ("a truth LED is found by a striped detection within this distance "
                                              "(or the detection's radius)", "px"),
    ("load_real_photos", "model"): ("LED-ID: `\"frequency\"` (decoder) or a model; unset: as `vlp-sim locate`",
                                    None),
    ("load_real_photos", "tolerance"): ("frequency decoder's relative tolerance", ""),
    ("load_real_photos", "photos"): ("one table per photo", None),
    ("load_real_photos", "file"): ("the photo, relative to photo_root", None),
    ("load_real_photos", "scene"): ("scene of the photo: room, LEDs, codebook, camera", None),
    ("load_real_photos", "leds"): ("truth: [{frequency_hz, center_px}, ...] (optional)", None),
    ("load_real_photos", "frequency_hz"): ("nominal drive frequency of a truth LED", "Hz"),
    ("load_real_photos", "center_px"): ("approximate centre (u, v) of a truth LED in the stored image", "px"),
    ("load_real_photos", "unmodulated_px"): ("centres of lamps without stripes, which must not be identified", None),
    ("load_real_photos", "camera_position_m"): ("ranges the photo's notes give for the camera: x, y, z", None),
    ("load_real_photos", "x"): ("noted camera x [low, high]", "m", "unset (not noted)"),
    ("load_real_photos", "y"): ("noted camera y [low, high]", "m", "unset (not noted)"),
    ("load_real_photos", "z"): ("noted camera z [low, high]", "m", "unset (not noted)"),
    ("load_real_photos", "note"): ("free text", None),
    ("load_sim_vs_real", "tolerance"): ("a quantity passes when the render's median is within this share of the "
                                        "photos'", ""),
    ("load_sim_vs_real", "seed"): ("seed of the renders' noise", ""),
    ("load_sim_vs_real", "reference_iso"): ("ISO the scenes' radiances hold at; a photo's EXIF ISO over it is its "
                                            "render's analog_gain", "", "unset (gain 1)"),
    ("load_sim_vs_real", "photos"): ("one table per photo", None), ("load_sim_vs_real", "file"): ("the photo", None),
    ("load_sim_vs_real", "scene"): ("scene of the photo (shipped name or path)", None),
    ("load_sim_vs_real", "group"): ("optional group name: medians per group of photos as well", None),
    ("load_sim_vs_real", "causes"): ("[causes.SCENE] QUANTITY = \"why the gap remains\", shown where a quantity "
                                     "misses the tolerance", None),
    ("load_sweep", "xy_m"): ("camera x, y drawn in [-xy_m, xy_m]", "m", None, ">= 0, <= half the room's "
                             "smaller side"),
}

#: Units from a key's suffix.
SUFFIX_UNITS = (("_px", "px"), ("_hz", "Hz"), ("_deg", "deg"), ("_s", "s"), ("_m", "m"), ("_e", "electrons"),
                ("_rel", ""), ("_bits", "bits"))
GETTERS = ("number", "integer", "boolean", "string", "vector", "range", "resource", "raw", "section", "sections")
#: Shipped-data kinds of the files of each file kind.
FOLDERS = {"scene": "scenes", "codebook": "led_profiles", "dataset": "experiments", "experiment": "experiments",
           "camera": "cameras", "real_photos": "experiments", "sim_vs_real": "experiments"}
_TYPES = {"number": "number", "integer": "integer", "boolean": "boolean", "string": "string",
          "raw": "any (checked by the parser)", "section": "table", "sections": "array of tables"}
_PACKAGE = Path(__file__).resolve().parent


@dataclass
class KeyRead:
    """One key as a getter read it."""

    kind: str          # file kind
    table: str         # dotted table ("" = the file's top level), array indices as []
    key: str
    getter: str
    default: object
    spec: dict
    doc: str | None
    units: str | None
    parser: str        # function that called the getter
    source: str        # module the parser is in
    inherited: bool    # the parser reads an override: defaults come from its base
    defaults: list = field(default_factory=list)
    specs: list = field(default_factory=list)
    getters: dict = field(default_factory=dict)  # every getter that read it -> its spec


def _table(prefix: str) -> str:
    return re.sub(r"\[\d+\]", "[]", prefix)


def _loader(kind: str):
    from .data.config import load_dataset_config
    from .sim.camera_file import load_camera_file
    from .sim.led import load_codebook
    from .sim.scene import load_scene
    from .study.experiment import load_experiment
    from .study.real_photos import load_real_photos
    from .study.sim_vs_real import load_sim_vs_real

    return {"scene": load_scene, "codebook": load_codebook, "dataset": load_dataset_config,
            "experiment": load_experiment, "camera": load_camera_file, "real_photos": load_real_photos,
            "sim_vs_real": load_sim_vs_real}[kind]


def _file_kind(path: Path) -> str | None:
    from .config import load_toml

    folder = path.parent.name
    if folder == "experiments":
        k = load_toml(path).get("kind", "dataset")
        return k if k in ("dataset", "experiment", "real_photos", "sim_vs_real") else None
    return {"scenes": "scene", "led_profiles": "codebook", "cameras": "camera"}.get(folder)


def _files() -> list:
    """(kind, path) of every shipped file and of every probe (written to a temporary folder)."""
    from .resources import data_dir

    out = []
    for folder in ("led_profiles", "cameras", "scenes", "experiments"):
        for p in sorted(data_dir(folder).glob("*.toml")):
            k = _file_kind(p)
            if k:
                out.append((k, p))
    return out


def collect() -> list:
    """Run every loader on the shipped files and the probes; return the keys read, merged."""
    records: dict = {}
    current: dict = {}

    def listener(sec: Section, name, getter, default, doc, units, spec, caller):
        if sec.path != current.get("path"):
            return  # a file the loader read on the way (a scene of a dataset): documented under its own kind
        parent = caller.f_back
        while parent is not None and caller.f_code in parent.f_code.co_consts:
            caller = parent  # a function nested in the parser: document it under the parser
            parent = caller.f_back
        code = caller.f_code
        params = code.co_varnames[: code.co_argcount + code.co_kwonlyargcount]
        inherited = "base" in params and caller.f_locals.get("base") is not None
        try:
            rel = Path(code.co_filename).resolve().relative_to(_PACKAGE.parent)
        except ValueError:
            rel = Path(code.co_filename).name
        k = (current["kind"], _table(sec.prefix), name)
        r = records.get(k)
        if r is None:
            r = records[k] = KeyRead(current["kind"], _table(sec.prefix), name, getter, default, dict(spec), doc,
                                     units, code.co_name, str(rel), inherited)
        r.inherited = r.inherited and inherited  # an override only if every read was one
        r.defaults.append(default)
        r.specs.append(dict(spec))
        r.getters.setdefault(getter, dict(spec))
        r.doc = r.doc or doc
        r.units = r.units or units

    KEY_LISTENERS.append(listener)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            files = _files()
            for kind, texts in PROBES.items():
                d = Path(tmp) / FOLDERS[kind]
                d.mkdir(exist_ok=True)
                for i, text in enumerate(texts):
                    p = d / f"probe_{kind}_{i}.toml"
                    p.write_text(text)
                    files.append((kind, p))
            for kind, path in files:
                current.update(kind=kind, path=path)
                _loader(kind)(path)
    finally:
        KEY_LISTENERS.remove(listener)
    return list(records.values())


def source_keys() -> list:
    """(module, function, key, getter) of every getter call with a literal key in the package source."""
    out = set()
    for p in sorted(_PACKAGE.rglob("*.py")):
        if p.name == "config.py" and p.parent == _PACKAGE:
            continue  # the getters themselves
        tree = ast.parse(p.read_text())
        tops = [n for n in tree.body if isinstance(n, ast.FunctionDef)]
        tops += [m for c in tree.body if isinstance(c, ast.ClassDef) for m in c.body if isinstance(m, ast.FunctionDef)]
        for fn in tops:
            for node in ast.walk(fn):
                if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) \
                        and node.func.attr in GETTERS and node.args and isinstance(node.args[0], ast.Constant) \
                        and isinstance(node.args[0].value, str) and not isinstance(node.func.value, ast.Constant):
                    out.add((str(p.relative_to(_PACKAGE.parent)), fn.name, node.args[0].value, node.func.attr))
    return sorted(out)


# -- formatting ----------------------------------------------------------------------------

def _num(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        if v > 2**20 and (v + 1) & v == 0:
            return f"2^{(v + 1).bit_length() - 1} - 1"
        if v >= 10**6 and str(v).rstrip("0") == "1":
            return f"1e{len(str(v)) - 1}"
        return str(v)
    if isinstance(v, float):
        return f"{v:g}" if math.isfinite(v) else str(v)
    return str(v)


def _value(v) -> str:
    if v is Section.REQUIRED:
        return "required"
    if v is None:
        return "unset"
    if isinstance(v, str):
        return f'`"{v}"`' if v else '`""`'
    if isinstance(v, (list, tuple)):
        return "`[" + ", ".join(_num(x) for x in v) + "]`"
    if isinstance(v, dict):
        return "optional" if not v else f"`{v}`"
    return f"`{_num(v)}`"


def _type(r: KeyRead) -> str:
    if len(r.getters) > 1:  # read by different getters in different branches (a range, or grid values)
        return " or ".join(_type(KeyRead(r.kind, r.table, r.key, g, None, spec, None, None, "", "", False))
                           for g, spec in r.getters.items())
    if r.getter == "vector":
        n = r.spec.get("length")
        return f"array of {n} numbers" if n else "array of numbers"
    if r.getter == "range":
        return "[low, high] (or one number)"
    if r.getter == "resource":
        return f"shipped name (`{r.spec['kind']}/`) or path"
    if r.getter == "sections":
        return f"array of tables (`[[{r.key}]]`)"
    t = _TYPES.get(r.getter, r.getter)
    if r.getter == "string" and r.spec.get("choices"):
        t += ": " + ", ".join(f"`{c}`" for c in r.spec["choices"])
    return t


def _bounds(r: KeyRead) -> str:
    if _entry(r)[3]:
        return _entry(r)[3]
    parts = []
    for end, ops in (("min", (">=", ">")), ("max", ("<=", "<"))):
        vals = {(s.get(end), bool(s.get(f"{end}_exclusive"))) for s in r.specs} - {(None, False)}
        if len(vals) > 1:
            parts.append(f"{ops[0]} a bound that depends on the file")
        elif vals:
            (v, ex), = vals
            parts.append(f"{ops[1] if ex else ops[0]} {_num(v)}")
    return ", ".join(parts)


def _default(r: KeyRead) -> str:
    if _entry(r)[2] and not r.inherited:
        return _entry(r)[2]
    if r.inherited:
        return "inherited"
    distinct = []
    for d in r.defaults:
        if not any(d is e or (type(d) is type(e) and d == e) for e in distinct):
            distinct.append(d)
    if len(distinct) > 1:
        return "depends on the file (see description)"
    return _value(distinct[0])


def _entry(r: KeyRead) -> tuple:
    d = DESCRIPTIONS.get((r.parser, f"{r.table}.{r.key}")) or DESCRIPTIONS.get((r.parser, r.key)) or ("", None)
    return tuple(d) + (None,) * (4 - len(d))


def _units(r: KeyRead) -> str:
    if r.units is not None:
        return r.units
    desc = _entry(r)
    if desc[1] is not None:
        return desc[1]
    if r.getter in ("section", "sections", "string", "boolean", "resource"):
        return ""
    for suffix, u in SUFFIX_UNITS:
        if r.key.endswith(suffix):
            return u
    return ""


def _description(r: KeyRead) -> str:
    return r.doc or _entry(r)[0]


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def render(records: list | None = None) -> str:
    """The reference as Markdown."""
    records = collect() if records is None else records
    seen_src = {(r.parser, r.key) for r in records}
    lines = ["# Configuration keys", "",
             "Generated by `python -m vlp_sim.doc_keys > docs/config_reference.md` from the parsers' own getters",
             "(type, default and bounds as the code checks them; `tests/test_doc_keys.py` fails when this file is",
             "stale). Units: SI inside; keys ending in `_deg` are degrees. \"inherited\": the table overrides",
             "another and each key defaults to the value it overrides. \"required\": the key must be given.",
             "Files named by a key may be shipped names (`paper_rig`) or paths relative to the file (docs/design.md",
             "section 2).", ""]
    for kind, (title, what) in KINDS.items():
        rows = [r for r in records if r.kind == kind]
        if kind == "experiment":
            ds = {(r.table, r.key) for r in records if r.kind == "dataset"}
            rows = [r for r in rows if (r.table, r.key) not in ds]
        lines += [f"## {title}", "", what[0].upper() + what[1:] + ".", ""]
        tables = []
        raw_arrays = {(f"{r.table}.{r.key}" if r.table else r.key) + "[]" for r in rows if r.getter == "raw"}
        rows = [r for r in rows if r.table not in raw_arrays]  # element checks of an array the parser reads
        for r in rows:
            if r.table not in tables:
                tables.append(r.table)
        for t in tables:
            trs = [r for r in rows if r.table == t]
            head = f"`[{t}]`" if t and not t.endswith("[]") else (f"`[[{t[:-2]}]]`" if t else "top level")
            lines += [f"### {head}", ""]
            lines += ["| key | type | units | default | range | description | read by |",
                      "|---|---|---|---|---|---|---|"]
            for r in trs:
                lines.append("| " + " | ".join(_cell(x) for x in (
                    f"`{r.key}`", _type(r), _units(r), _default(r), _bounds(r), _description(r),
                    f"`{r.parser}` ({r.source.split(':')[0]})")) + " |")
            lines.append("")
    missing = [(rel, fn, key, getter) for rel, fn, key, getter in source_keys() if (fn, key) not in seen_src]
    if missing:
        lines += ["## Keys no shipped file or probe reaches", "",
                  "Read by a getter in a branch that neither a shipped file nor a probe of `vlp_sim/doc_keys.py` "
                  "takes (type from the getter only):", "",
                  "| key | getter | read by |", "|---|---|---|"]
        for rel, fn, key, getter in missing:
            lines.append(f"| `{key}` | {getter} | `{fn}` ({rel}) |")
        lines.append("")
    return "\n".join(lines).rstrip("\n") + "\n"


def stale_descriptions(records: list | None = None) -> list:
    """Entries of :data:`DESCRIPTIONS` that no parser reads any more."""
    records = collect() if records is None else records
    have = {(r.parser, r.key) for r in records} | {(r.parser, f"{r.table}.{r.key}") for r in records}
    have |= {(fn, key) for _, fn, key, _ in source_keys()}
    return sorted(k for k in DESCRIPTIONS if k not in have)


def main() -> int:
    sys.stdout.write(render())
    return 0


if __name__ == "__main__":
    sys.exit(main())
