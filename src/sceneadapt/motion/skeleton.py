"""The T2M 22-joint skeleton and the 263-d feature layout (docs/facts.md §1.1, §1.2).

Everything here is a constant that other modules import: joint names and parents, the kinematic
chains the IK/FK walk, the unit rest directions ("raw offsets"), the target skeleton's bone
lengths, and the slices of the 263-d HumanML3D feature vector.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NUM_JOINTS = 22
FEATURE_DIM = 263

# Feature groups of the 263-d vector (docs/facts.md §1.1). Also the groups whose std the
# reference replaces by the group mean (§1.3 step 4), in this order.
FEATURE_GROUPS: dict[str, slice] = {
    "root_rot": slice(0, 1),  # root Y rotation velocity (half-angle, rad/frame); abs form: angle
    "root_vel": slice(1, 3),  # root x/z velocity in the next frame's facing frame; abs form: x/z
    "root_y": slice(3, 4),  # root height (m)
    "ric": slice(4, 67),  # joints 1..21, root-relative x/z, facing +Z, absolute y
    "rot": slice(67, 193),  # joints 1..21 local rotations, cont6d
    "local_vel": slice(193, 259),  # all 22 joints' velocities in the facing frame
    "contacts": slice(259, 263),  # foot contacts [L_ankle, L_foot, R_ankle, R_foot]
}


@dataclass(frozen=True)
class Skeleton:
    """A kinematic skeleton: names, parents, chains and rest offsets (see :data:`T2M_SKELETON`)."""

    names: tuple[str, ...]
    parents: tuple[int, ...]
    kinematic_chain: tuple[tuple[int, ...], ...]
    raw_offsets: np.ndarray  # (J, 3) unit rest direction of each joint's bone (root: zeros)
    target_bone_lengths: np.ndarray  # (J,) metres; [0] = 0 for the root
    left: tuple[int, ...]  # left-side joints, paired index-by-index with ``right``
    right: tuple[int, ...]
    face_joints: tuple[int, int, int, int]  # (r_hip, l_hip, r_shoulder, l_shoulder)
    feet_left: tuple[int, int]  # (ankle, foot)
    feet_right: tuple[int, int]

    @property
    def num_joints(self) -> int:
        return len(self.names)

    @property
    def target_offsets(self) -> np.ndarray:
        """(J, 3) target offsets = bone length × raw direction (the reference's ``tgt_offsets``)."""
        return self.raw_offsets * self.target_bone_lengths[:, None]

    @property
    def mirror_permutation(self) -> np.ndarray:
        """(J,) index map that swaps left and right joints."""
        perm = np.arange(self.num_joints)
        perm[list(self.left)] = self.right
        perm[list(self.right)] = self.left
        return perm

    def index(self, name: str) -> int:
        return self.names.index(name)


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


T2M_SKELETON = Skeleton(
    names=(
        "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
        "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
        "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
        "left_wrist", "right_wrist",
    ),
    parents=(-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19),
    # right leg, left leg, spine -> head, right arm, left arm (paramUtil.t2m_kinematic_chain)
    kinematic_chain=(
        (0, 2, 5, 8, 11), (0, 1, 4, 7, 10), (0, 3, 6, 9, 12, 15), (9, 14, 17, 19, 21), (9, 13, 16, 18, 20),
    ),
    raw_offsets=_frozen(np.array(
        [[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, -1, 0], [0, 1, 0], [0, -1, 0],
         [0, -1, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1], [0, 1, 0], [1, 0, 0], [-1, 0, 0], [0, 0, 1],
         [0, -1, 0], [0, -1, 0], [0, -1, 0], [0, -1, 0], [0, -1, 0], [0, -1, 0]], dtype=np.float64)),
    # Bone lengths of the reference target skeleton (frame 0 of HumanML3D joints/000021.npy,
    # docs/facts.md §1.2). Derived: the per-frame bone lengths of the released
    # new_joints/012314.npy, constant to 2e-6 m, agreeing with the facts' 3-decimal values.
    target_bone_lengths=_frozen(np.array(
        [0.0, 0.1030740, 0.1098834, 0.1315682, 0.3936232, 0.3901882, 0.1431902, 0.4324330,
         0.4256434, 0.0573647, 0.1433818, 0.1494191, 0.2193600, 0.1374868, 0.1433828, 0.1030392,
         0.1316140, 0.1229844, 0.2568399, 0.2630919, 0.2660118, 0.2698763], dtype=np.float64)),
    left=(1, 4, 7, 10, 13, 16, 18, 20),
    right=(2, 5, 8, 11, 14, 17, 19, 21),
    face_joints=(2, 1, 17, 16),
    feet_left=(7, 10),
    feet_right=(8, 11),
)

# Lower-leg joints whose offsets set the leg-length scale of the uniform skeleton (l_idx1, l_idx2).
LEG_SCALE_JOINTS = (5, 8)
FEET_THRESHOLD = 0.002  # squared per-frame displacement, m² (docs/facts.md §1.3 step 5)
FPS = 20
