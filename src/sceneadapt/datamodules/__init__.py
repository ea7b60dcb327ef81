"""sceneadapt.datamodules."""

from sceneadapt.datamodules.batch import BATCH_KEYS, MotionCollate, MotionSample, check_batch, collate_motion, lengths_to_pad_mask
from sceneadapt.datamodules.humanml3d import HumanML3DDataModule, HumanML3DDataset
from sceneadapt.datamodules.sceneadapt_mix import SceneAdaptDataModule
from sceneadapt.datamodules.trumans import TrumansClips, TrumansCollate, TrumansDataModule
from sceneadapt.datamodules.trumans_release import TrumansRelease, TrumansSequence
