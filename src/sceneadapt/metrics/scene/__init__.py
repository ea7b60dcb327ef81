"""Scene metrics (torchmetrics): CFR, MMP, JCR and penetration ZR/P50/P90 (paper "Evaluation Metrics").

Functional twins for one-off use live in :mod:`sceneadapt.metrics.scene.functional`
(``functional.collision_frame_ratio(joints, sdf, mask)`` etc.; their names are the metric modules').
"""

from sceneadapt.metrics.scene import functional
from sceneadapt.metrics.scene.base import SceneCollisionMetric
from sceneadapt.metrics.scene.collision_frame_ratio import CollisionFrameRatio
from sceneadapt.metrics.scene.functional import DEFAULT_DELTA, CollisionSums, FrameCollisions, frame_collisions, joint_signed_distance, scene_metrics_per_clip
from sceneadapt.metrics.scene.joint_collision_ratio import JointCollisionRatio
from sceneadapt.metrics.scene.mean_max_penetration import MeanMaxPenetration
from sceneadapt.metrics.scene.penetration_stats import PenetrationStats

__all__ = [
    "DEFAULT_DELTA",
    "CollisionFrameRatio",
    "CollisionSums",
    "FrameCollisions",
    "JointCollisionRatio",
    "MeanMaxPenetration",
    "PenetrationStats",
    "SceneCollisionMetric",
    "frame_collisions",
    "functional",
    "joint_signed_distance",
    "scene_metrics_per_clip",
]
