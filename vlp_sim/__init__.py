"""vlp_sim: rolling-shutter simulator and dataset generator for image-sensor visible light positioning.

Public API (one place per concept): scenes (:func:`load_scene`), camera model
(:class:`Camera`, :class:`Pose`), LED drives (:class:`LedProfile`), rendering
(:func:`render_frame`, :class:`FrameRenderer`), detection (:func:`detect_leds`),
LED-ID classification (:class:`LedIdClassifier`), pose solving
(:func:`solve_pose`) and end-to-end positioning (:func:`locate`). Heavier modules
(Mitsuba, scikit-learn) load on first use.
"""
__version__ = "0.1.0"

from .camera import Camera, Pose  # noqa: E402
from .config import ConfigError, VlpSimError  # noqa: E402
from .led import Codebook, LedProfile, load_codebook  # noqa: E402
from .scene import Scene, load_scene  # noqa: E402
from .frame import Frame, FrameRenderer, render_frame  # noqa: E402

_LAZY = {
    "detect_leds": "detection", "LedObservation": "detection", "FEATURES_PAPER": "detection",
    "FEATURES_EXTENDED": "detection",
    "solve_pose": "solver", "Fix": "solver", "project_residual": "solver",
    "LedIdClassifier": "classification",
    "locate": "pipeline", "locate_detailed": "pipeline",
    "generate_dataset": "dataset", "validate_dataset": "dataset", "load_dataset_config": "dataset",
    "load_experiment": "experiment", "run_experiment": "experiment",
}


def __getattr__(name):
    # Keeps `import vlp_sim` light: scikit-learn and friends load when first used.
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'vlp_sim' has no attribute {name!r}")


__all__ = ["Camera", "Pose", "ConfigError", "VlpSimError", "Codebook", "LedProfile", "load_codebook",
           "Scene", "load_scene", "Frame", "FrameRenderer", "render_frame", *_LAZY]
