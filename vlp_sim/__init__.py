"""vlp_sim: rolling-shutter simulator and dataset generator for image-sensor visible light positioning."""
__version__ = "0.1.0"

from .camera import Camera, Pose  # noqa: E402
from .config import ConfigError, VlpSimError  # noqa: E402
from .led import Codebook, LedProfile, load_codebook  # noqa: E402
from .scene import Scene, load_scene  # noqa: E402
from .frame import Frame, FrameRenderer, render_frame  # noqa: E402

__all__ = ["Camera", "Pose", "ConfigError", "VlpSimError", "Codebook", "LedProfile", "load_codebook",
           "Scene", "load_scene", "Frame", "FrameRenderer", "render_frame"]
