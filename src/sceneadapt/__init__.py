"""sceneadapt: make any text-to-motion diffusion transformer scene-aware (SceneAdapt)."""

__version__ = "0.1.0"


def __getattr__(name: str):
    # ``from sceneadapt import SceneAdaptPipeline`` without importing torch for ``sceneadapt --version``
    if name in ("SceneAdaptPipeline", "Motion"):
        from sceneadapt import pipeline

        return getattr(pipeline, name)
    raise AttributeError(f"module 'sceneadapt' has no attribute {name!r}")
