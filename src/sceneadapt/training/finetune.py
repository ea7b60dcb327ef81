"""Fine-tuning a Stage 0 checkpoint on other data: the ``FineTune`` callback.

    trainer:
      callbacks:
        - class_path: sceneadapt.training.FineTune
          init_args: {ckpt: runs/stage0/checkpoints/last.ckpt, stats: checkpoint}

Before the model's ``setup`` it loads the checkpoint's backbone weights (strictly: the recipe's
architecture must be the checkpoint's) and settles the normalisation statistics one of two ways:

- ``stats: checkpoint`` keeps the statistics the checkpoint was trained with and makes the
  DataModule normalise the new data with them, so the network sees inputs in the space it learned
  (the choice for data like the original: more of the same kind, another subject);
- ``stats: data`` takes the new data's statistics (the DataModule's, as for a fresh run): the
  right choice when the new data's distribution differs (another frame rate of motion, another
  capture setup); the first steps then re-adapt the input and output layers.

Optimiser state and the step counter start fresh (this is initialisation, not ``--ckpt_path`` resume).
"""

from __future__ import annotations

from typing import Any

import lightning as L
import torch

from sceneadapt.errors import InputError


class FineTune(L.Callback):
    """Args: ckpt: the Stage 0 checkpoint to start from. stats: ``"checkpoint"`` or ``"data"``."""

    def __init__(self, ckpt: str, stats: str = "checkpoint"):
        if stats not in ("checkpoint", "data"):
            raise InputError("FineTune.stats", f"must be 'checkpoint' or 'data', got {stats!r}")
        self.ckpt, self.stats = ckpt, stats
        self._done = False

    def setup(self, trainer: L.Trainer, pl_module: Any, stage: str) -> None:
        from sceneadapt.motion import Normalizer
        from sceneadapt.stages.checkpoint import read_checkpoint

        if self._done or stage != "fit":
            return
        ckpt = read_checkpoint(self.ckpt)
        sd = ckpt["state_dict"]
        base = {k[len("backbone."):]: v for k, v in sd.items() if k.startswith("backbone.")}
        try:
            pl_module.backbone.load_state_dict(base, strict=True)
        except RuntimeError as e:
            raise InputError(self.ckpt, f"backbone does not fit the recipe's model ({str(e).splitlines()[0]})") from None
        hp = ckpt["hyper_parameters"]
        if bool(hp.get("abs_root", True)) != bool(pl_module.abs_root):
            raise InputError(self.ckpt, f"trained with abs_root={hp.get('abs_root')}, the recipe says {pl_module.abs_root}")
        if self.stats == "checkpoint":
            dm = trainer.datamodule
            if not hasattr(dm, "use_normalizer"):
                raise InputError(self.ckpt, f"stats: checkpoint needs a DataModule with use_normalizer(); "
                                            f"{type(dm).__name__} has none (use stats: data)")
            with torch.no_grad():
                pl_module.mean.copy_(sd["mean"])
                pl_module.std.copy_(sd["std"])
            dm.use_normalizer(Normalizer(sd["mean"].numpy(), sd["std"].numpy()))
        self._done = True
