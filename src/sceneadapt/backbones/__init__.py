"""Text-to-motion transformer backbones and the spec adapters attach by."""

from sceneadapt.backbones.mdm import MDM
from sceneadapt.backbones.spec import BackboneSpec

__all__ = ["MDM", "BackboneSpec"]
