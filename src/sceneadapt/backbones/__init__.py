"""Text-to-motion transformer backbones and the spec adapters attach by."""

from sceneadapt.backbones.spec import BackboneSpec

__all__ = ["BackboneSpec"]
