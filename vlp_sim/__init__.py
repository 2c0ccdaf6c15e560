"""vlp_sim: rolling-shutter simulator and dataset generator for image-sensor visible light positioning.

The package is layered, each layer importing only the ones below it:

- base: :mod:`~vlp_sim.version`, :mod:`~vlp_sim.errors`, :mod:`~vlp_sim.config`, :mod:`~vlp_sim.io`,
  :mod:`~vlp_sim.resources`, :mod:`~vlp_sim.seeds`, :mod:`~vlp_sim.backend`;
- :mod:`vlp_sim.sim`: camera, LED drives, sensor, scene, Mitsuba scene,
  rendering, labelled frames;
- :mod:`vlp_sim.vlp`: detection, features, LED-ID classifier, pose solver,
  locate (image in, pose out);
- :mod:`vlp_sim.data`: dataset configs, plans, shards, executors, export,
  validation, feature tables;
- :mod:`vlp_sim.study`: experiments, sweeps, LED-ID training and reports, plots;
- :mod:`vlp_sim.api`: argument checks of the entry points below whose modules
  do not check them;
- :mod:`vlp_sim.cli`: the ``vlp-sim`` command.

The names below are the public API. Heavier modules (Mitsuba, scikit-learn) load
on first use.
"""
from .errors import ConfigError, VlpSimError
from .sim.camera import Camera, Pose
from .sim.led import Codebook, LedProfile
from .sim.scene import Scene, load_scene
from .version import __version__  # noqa: F401 - the package version

_LAZY = {
    # render_frame, FrameRenderer, locate, locate_detailed and load_codebook are
    # those of sim.frame, vlp.locate and sim.led behind an argument check (api.py).
    "Frame": "sim.frame", "FrameRenderer": "api", "render_frame": "api", "load_codebook": "api",
    "detect_leds": "vlp.detection", "LedObservation": "vlp.detection", "FEATURES_PAPER": "vlp.detection",
    "FEATURES_EXTENDED": "vlp.detection",
    "solve_pose": "vlp.solver", "Fix": "vlp.solver", "project_residual": "vlp.solver",
    "LedIdClassifier": "vlp.classifier",
    "solve_pose_batch": "vlp.solver_batch", "solve_exact_batch": "vlp.solver_batch",
    "locate": "api", "locate_detailed": "api",
    "FrequencyDecoder": "vlp.decoder", "fit_row_time": "vlp.row_time", "load_camera_file": "sim.camera_file",
    "read_image": "io",
    "generate_dataset": "data.export", "validate_dataset": "data.validate", "load_dataset_config": "data.config",
    "load_experiment": "study.experiment", "run_experiment": "study.experiment",
}


def __getattr__(name):
    # Keeps `import vlp_sim` light: Mitsuba, scikit-learn and friends load when first used.
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'vlp_sim' has no attribute {name!r}")


__all__ = ["Camera", "Pose", "ConfigError", "VlpSimError", "Codebook", "LedProfile",
           "Scene", "load_scene", *_LAZY]
