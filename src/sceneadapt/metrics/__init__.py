"""sceneadapt.metrics: torchmetrics ``Metric``s, one per file (functional twins in ``functional``).

- text–motion, over an evaluator's embeddings: ``FID``, ``RPrecision``, ``MMDist``, ``Diversity``,
  ``MultiModality`` (evaluators in :mod:`sceneadapt.metrics.evaluator`);
- motion: ``KeyframeMJPE``, ``FootSkating``, ``SkatingRatio``;
- scene (:mod:`sceneadapt.metrics.scene`): ``CollisionFrameRatio``, ``MeanMaxPenetration``,
  ``JointCollisionRatio``, ``PenetrationStats``.
"""

from sceneadapt.metrics.diversity import Diversity
from sceneadapt.metrics.fid import FID
from sceneadapt.metrics.foot_skating import FootSkating
from sceneadapt.metrics.keyframe_mjpe import KeyframeMJPE
from sceneadapt.metrics.mm_dist import MMDist
from sceneadapt.metrics.multimodality import MultiModality
from sceneadapt.metrics.r_precision import RPrecision
from sceneadapt.metrics.scene import CollisionFrameRatio, JointCollisionRatio, MeanMaxPenetration, PenetrationStats
from sceneadapt.metrics.skating_ratio import SkatingRatio

__all__ = [
    "FID",
    "CollisionFrameRatio",
    "Diversity",
    "FootSkating",
    "JointCollisionRatio",
    "KeyframeMJPE",
    "MMDist",
    "MeanMaxPenetration",
    "MultiModality",
    "PenetrationStats",
    "RPrecision",
    "SkatingRatio",
]
