"""One LightningModule per stage: ``TextToMotion`` (0), ``Inbetweening`` (1), ``SceneAware`` (2); ``CondMDI``,
the Table 3 baseline trained in Stage 1's place."""

from sceneadapt.stages.checkpoint import load_stage, read_checkpoint
from sceneadapt.stages.common import Conditions, MotionDiffusionModule
from sceneadapt.stages.condmdi import CondMDI
from sceneadapt.stages.inbetween import Inbetweening
from sceneadapt.stages.scene_aware import SceneAware
from sceneadapt.stages.t2m import TextToMotion

__all__ = ["CondMDI", "Conditions", "Inbetweening", "MotionDiffusionModule", "SceneAware", "TextToMotion", "load_stage", "read_checkpoint"]
