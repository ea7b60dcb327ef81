"""Text–motion evaluators: the released T2M evaluator (pickle-free loader) and a trainable
contrastive one. Both give ``embed_motion`` / ``embed_text`` co-embeddings for the FID,
R-precision, MM-Dist, Diversity and MultiModality metrics."""

from sceneadapt.metrics.evaluator.contrastive import ContrastiveEvaluator, MotionTransformerEncoder
from sceneadapt.metrics.evaluator.glove import CONVERT_COMMAND, POS_CLASSES, VIP_WORDS, GloveVocabulary
from sceneadapt.metrics.evaluator.t2m import T2MEvaluator

__all__ = [
    "T2MEvaluator",
    "GloveVocabulary",
    "ContrastiveEvaluator",
    "MotionTransformerEncoder",
    "POS_CLASSES",
    "VIP_WORDS",
    "CONVERT_COMMAND",
]
