"""Text-to-motion transformer backbones, the protocol a stage's backbone meets and the spec adapters attach by."""

from sceneadapt.backbones.conditioning import null_text
from sceneadapt.backbones.mdm import MDM, MDMConfig
from sceneadapt.backbones.protocol import BackboneClass, MotionBackbone, backbone_config, build_backbone
from sceneadapt.backbones.spec import BackboneSpec

__all__ = ["MDM", "BackboneClass", "BackboneSpec", "MDMConfig", "MotionBackbone", "backbone_config", "build_backbone",
           "null_text"]
