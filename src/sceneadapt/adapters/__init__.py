"""sceneadapt.adapters: attach adapters to any transformer motion backbone by forward hooks.

One registration line per kind (PEFT habit); third-party kinds register through the entry-point
group ``sceneadapt.adapters``.
"""

from sceneadapt.adapters.base import (
    Adapter,
    AdapterConfig,
    AdapterContext,
    TokenLayout,
    WeightSwapAdapter,
    check_config_class,
    get_adapter_kind,
    register_adapter,
    registered_kinds,
    unregister_adapter,
)
from sceneadapt.adapters.cakey import CaKeyAdapter, CaKeyConfig
from sceneadapt.adapters.controlnet import ControlNetAdapter, ControlNetConfig
from sceneadapt.adapters.inject import AdapterHandle, inject, match_blocks
from sceneadapt.adapters.io import backbone_fingerprint, config_path, load_adapters, read_adapter_config, save_adapters
from sceneadapt.adapters.lora import LoRAAdapter, LoRAConfig
from sceneadapt.adapters.sceneco import SceneCoAdapter, SceneCoConfig
from sceneadapt.backbones.spec import BackboneSpec, infer_spec, infer_transformer_encoder_spec, transformer_encoder_spec

register_adapter("cakey", CaKeyConfig, CaKeyAdapter)
register_adapter("sceneco", SceneCoConfig, SceneCoAdapter)
register_adapter("lora", LoRAConfig, LoRAAdapter)
register_adapter("controlnet", ControlNetConfig, ControlNetAdapter)

__all__ = [
    "Adapter",
    "AdapterConfig",
    "AdapterContext",
    "AdapterHandle",
    "BackboneSpec",
    "CaKeyAdapter",
    "CaKeyConfig",
    "ControlNetAdapter",
    "ControlNetConfig",
    "LoRAAdapter",
    "LoRAConfig",
    "SceneCoAdapter",
    "SceneCoConfig",
    "TokenLayout",
    "WeightSwapAdapter",
    "backbone_fingerprint",
    "check_config_class",
    "config_path",
    "get_adapter_kind",
    "infer_spec",
    "infer_transformer_encoder_spec",
    "inject",
    "load_adapters",
    "match_blocks",
    "read_adapter_config",
    "register_adapter",
    "registered_kinds",
    "save_adapters",
    "transformer_encoder_spec",
    "unregister_adapter",
]
