"""sceneadapt: make any text-to-motion diffusion transformer scene-aware (SceneAdapt)."""

__version__ = "0.1.0"
