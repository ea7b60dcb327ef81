"""sceneadapt.motion: the T2M skeleton, 263-d HumanML3D features and their inverse, root forms,
normalisation, mirroring, IK/FK, keyframe warping and BVH import (docs/facts.md §1, §3.1)."""

from sceneadapt.motion.bvh import bvh_to_t2m, load_bvh
from sceneadapt.motion.features import (
    CanonicalFrame,
    canonical_frame,
    canonical_joints,
    check_features,
    check_joints,
    features_from_joints,
    joints_from_features,
    mirror,
    to_abs_root,
    to_rel_root,
)
from sceneadapt.motion.kinematics import forward_kinematics, inverse_kinematics, uniform_skeleton
from sceneadapt.motion.normalizer import Normalizer
from sceneadapt.motion.skeleton import FEATURE_DIM, FEATURE_GROUPS, FEET_THRESHOLD, FPS, NUM_JOINTS, T2M_SKELETON, Skeleton
from sceneadapt.motion.warp import KEYFRAME_WARPS, ROOT_CHANNELS, check_keyframe_warp, keyframe_warp_channels, warp_to_keyframes

__all__ = [
    "FEATURE_DIM",
    "FEATURE_GROUPS",
    "FEET_THRESHOLD",
    "FPS",
    "KEYFRAME_WARPS",
    "ROOT_CHANNELS",
    "NUM_JOINTS",
    "Normalizer",
    "Skeleton",
    "T2M_SKELETON",
    "bvh_to_t2m",
    "CanonicalFrame",
    "canonical_frame",
    "canonical_joints",
    "check_features",
    "check_joints",
    "check_keyframe_warp",
    "features_from_joints",
    "forward_kinematics",
    "inverse_kinematics",
    "load_bvh",
    "joints_from_features",
    "keyframe_warp_channels",
    "mirror",
    "to_abs_root",
    "to_rel_root",
    "uniform_skeleton",
    "warp_to_keyframes",
]
