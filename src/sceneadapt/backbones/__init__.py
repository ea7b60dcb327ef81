"""Text-to-motion transformer backbones and the spec adapters attach by."""

from sceneadapt.backbones.mdm import MDM, MDMConfig
from sceneadapt.backbones.spec import BackboneSpec

__all__ = ["MDM", "BackboneSpec", "MDMConfig"]
