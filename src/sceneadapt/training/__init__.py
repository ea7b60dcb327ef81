"""The training runtime around the stage modules: LightningCLI with the recipes' defaults, the run
guard, exact resumption, the prediction writer and the fine-tune callback."""

from sceneadapt.training.finetune import FineTune
from sceneadapt.training.predict_writer import MotionPredictionWriter

__all__ = ["FineTune", "MotionPredictionWriter"]
