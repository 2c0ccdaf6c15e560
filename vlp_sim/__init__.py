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
- :mod:`vlp_sim.cli`: the ``vlp-sim`` command.

The names below are the public API. Heavier modules (Mitsuba, scikit-learn) load
on first use.
"""
from .errors import ConfigError, VlpSimError
from .sim.camera import Camera, Pose
from .sim.led import Codebook, LedProfile, load_codebook
from .sim.scene import Scene, load_scene
from .version import __version__

_LAZY = {
    "Frame": "sim.frame", "FrameRenderer": "sim.frame", "render_frame": "sim.frame",
    "detect_leds": "vlp.detection", "LedObservation": "vlp.detection", "FEATURES_PAPER": "vlp.detection",
    "FEATURES_EXTENDED": "vlp.detection",
    "solve_pose": "vlp.solver", "Fix": "vlp.solver", "project_residual": "vlp.solver",
    "LedIdClassifier": "vlp.classifier",
    "locate": "vlp.locate", "locate_detailed": "vlp.locate",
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


__all__ = ["Camera", "Pose", "ConfigError", "VlpSimError", "Codebook", "LedProfile", "load_codebook",
           "Scene", "load_scene", *_LAZY]
