"""sceneadapt: make any text-to-motion diffusion transformer scene-aware (SceneAdapt)."""

from sceneadapt._version import __version__

__all__ = ["Motion", "SceneAdaptPipeline", "__version__"]


def __getattr__(name: str):
    # ``from sceneadapt import SceneAdaptPipeline`` without importing torch for ``sceneadapt --version``
    if name in ("SceneAdaptPipeline", "Motion"):
        from sceneadapt import pipeline

        return getattr(pipeline, name)
    raise AttributeError(f"module 'sceneadapt' has no attribute {name!r}")
