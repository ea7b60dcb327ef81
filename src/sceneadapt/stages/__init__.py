"""One LightningModule per stage: ``TextToMotion`` (0), ``Inbetweening`` (1), ``SceneAware`` (2)."""

from sceneadapt.stages.checkpoint import load_stage, read_checkpoint
from sceneadapt.stages.common import Conditions, MotionDiffusionModule
from sceneadapt.stages.inbetween import Inbetweening
from sceneadapt.stages.scene_aware import SceneAware
from sceneadapt.stages.t2m import TextToMotion

__all__ = ["Conditions", "Inbetweening", "MotionDiffusionModule", "SceneAware", "TextToMotion", "load_stage", "read_checkpoint"]
