"""``sceneadapt predict`` writes what it predicts: a Lightning ``BasePredictionWriter``.

Every stage's ``predict_step`` returns ``{"motion": (B, T, 263) normalised, "joints": (B, T, 22, 3),
"lengths": (B,), "text": [...] (when the batch has captions)}``. At the end of the predict epoch the
writer gathers them into ``<output_dir>/results.npz``, the bundle ``generate`` writes
(:mod:`sceneadapt.export.bundle`): joints, de-normalised features, texts, lengths; ``seeds`` is -1
(predictions are drawn from the trainer's global seed, ``seed_everything``). Under DDP each rank
writes ``results-rank<r>.npz``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

from lightning.pytorch.callbacks import BasePredictionWriter


class MotionPredictionWriter(BasePredictionWriter):
    """Args: output_dir: where ``results.npz`` goes (default ``<default_root_dir>/predictions``)."""

    def __init__(self, output_dir: str | None = None):
        super().__init__(write_interval="epoch")
        self.output_dir = output_dir

    def write_on_epoch_end(self, trainer: Any, pl_module: Any, predictions: Sequence[Any], batch_indices: Any) -> None:
        from sceneadapt.export.bundle import write_bundle

        if not predictions:
            return
        joints, feats, texts, lengths = [], [], [], []
        for pred in _flatten(predictions):
            motion = pl_module.denormalize(pred["motion"]).detach().cpu().numpy()
            joint = pred["joints"].detach().cpu().numpy()
            n = pred["lengths"].detach().cpu().numpy()
            caps = pred.get("text") or [""] * len(n)
            for i, L in enumerate(n.tolist()):
                joints.append(joint[i, :L])
                feats.append(motion[i, :L])
                texts.append(str(caps[i]))
                lengths.append(L)
        out = Path(self.output_dir or Path(trainer.default_root_dir) / "predictions")
        out.mkdir(parents=True, exist_ok=True)
        name = "results.npz" if trainer.world_size == 1 else f"results-rank{trainer.global_rank}.npz"
        path = write_bundle(out / name, joints, feats, texts, [-1] * len(joints))
        print(f"sceneadapt predict: wrote {len(joints)} samples to {path}")


def _flatten(predictions: Sequence[Any]) -> list[dict]:
    """Lightning nests predictions per dataloader when there are several."""
    if predictions and isinstance(predictions[0], list):
        return [p for group in predictions for p in group]
    return list(predictions)
