"""sceneadapt.text: caption -> embedding encoders (``encode(list[str]) -> (B, D)``) and their cache."""

from sceneadapt.text.base import TextEncoder
from sceneadapt.text.cache import CachedTextEncoder, EmbeddingCache, text_digest
from sceneadapt.text.clip import CLIPTextEncoder
from sceneadapt.text.factory import build_text_encoder, text_encoder_dim
from sceneadapt.text.hashing import HashTextEncoder
from sceneadapt.text.minilm import MINILM_NAME, MiniLMEncoder

__all__ = [
    "TextEncoder",
    "HashTextEncoder",
    "MiniLMEncoder",
    "MINILM_NAME",
    "CLIPTextEncoder",
    "CachedTextEncoder",
    "EmbeddingCache",
    "text_digest",
    "build_text_encoder",
    "text_encoder_dim",
]
