"""``sceneadapt fit|validate|test|predict``: LightningCLI with the project's defaults.

- omegaconf parser mode and subclass mode: a recipe names ``model.class_path`` and
  ``data.class_path`` (see ``recipes/``), and ``${...}`` interpolation works inside recipes;
- the config is saved next to the logs, overwriting on a rerun (a rerun never aborts);
- checkpoints: ``last.ckpt`` plus the best by ``val/loss``; resume with ``--ckpt_path last``;
- ``predict`` writes ``<default_root_dir>/predictions/results.npz`` (:class:`MotionPredictionWriter`);
- CSV and TensorBoard loggers; Lightning's own progress bar and strategies (``--trainer.strategy=ddp``,
  ``--trainer.devices``, ``--trainer.num_nodes``);
- checkpoint files are written atomically (temp file + rename) by :class:`AtomicCheckpointIO`;
- a recipe with an unknown key or a wrong type gives jsonargparse's message as one line, exit 2.
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path
from typing import Any

import torch
from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO
from lightning.pytorch import LightningDataModule, LightningModule
from lightning.pytorch.callbacks import ModelCheckpoint, RichProgressBar
from lightning.pytorch.cli import LightningCLI

from sceneadapt.errors import InputError
from sceneadapt.io import atomic_path
from sceneadapt.stages.predict_writer import MotionPredictionWriter


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning checkpoints through temp file + rename, so a killed run never leaves a torn file."""

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options=None) -> None:
        with atomic_path(path) as tmp:
            torch.save(checkpoint, tmp)

    def load_checkpoint(self, path, map_location=None, weights_only=None) -> dict[str, Any]:
        # No pickle on any load path: every state we save is plain tensors/containers/primitives.
        return torch.load(path, map_location=map_location or "cpu", weights_only=True)


class StepProgressBar(RichProgressBar):
    """Lightning's rich bar, described for step-budgeted runs: ``Epoch 3 · step 120/3000`` where the
    stock bar prints ``Epoch 3/-2`` (``max_epochs - 1`` with no epoch limit)."""

    def _get_train_description(self, current_epoch: int) -> str:
        trainer = self.trainer
        text = f"Epoch {current_epoch}"
        if trainer.max_epochs is not None and trainer.max_epochs > 0:
            text += f"/{trainer.max_epochs - 1}"
        if trainer.max_steps is not None and trainer.max_steps > 0:
            text += f" · step {trainer.global_step}/{trainer.max_steps}"
        return f"{text:{len(self.validation_description)}}"


class SceneAdaptCLI(LightningCLI):
    def instantiate_trainer(self, **kwargs: Any):
        # Default loggers: CSV and TensorBoard side by side under default_root_dir/logs, unless the
        # recipe names its own (``trainer.logger``) or turns logging off (``trainer.logger: false``).
        cfg = self.config_init[self.subcommand]["trainer"] if self.subcommand else self.config_init["trainer"]
        if cfg.get("logger") in (None, True):
            from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger

            root = cfg.get("default_root_dir") or "."
            csv = CSVLogger(root, name="logs")
            cfg["logger"] = [csv, TensorBoardLogger(root, name="logs", version=csv.version)]
        trainer = super().instantiate_trainer(**kwargs)
        for i, cb in enumerate(trainer.callbacks):  # Lightning's default bar -> one that reads right
            if type(cb) is RichProgressBar:
                trainer.callbacks[i] = StepProgressBar()
        # Checkpoints at a fixed place, <default_root_dir>/checkpoints/{last,best}.ckpt, so that the next
        # stage's recipe can name its base and `--ckpt_path last` resumes whatever the logger version.
        for cb in trainer.checkpoint_callbacks:
            if getattr(cb, "dirpath", None) is None:
                cb.dirpath = str(Path(trainer.default_root_dir) / "checkpoints")
        return trainer


def _trainer_defaults() -> dict[str, Any]:
    return {
        "callbacks": [
            ModelCheckpoint(
                filename="best",
                auto_insert_metric_name=False,
                monitor="val/loss",
                mode="min",
                save_top_k=1,
                save_last=True,
                enable_version_counter=False,
            ),
            MotionPredictionWriter(),  # `predict` writes <default_root_dir>/predictions/results.npz
        ],
        "plugins": [{"class_path": "sceneadapt.stages.lightning_cli.AtomicCheckpointIO"}],
    }


def build_cli(args: list[str], run: bool = True) -> LightningCLI:
    return SceneAdaptCLI(
        LightningModule,
        LightningDataModule,
        subclass_mode_model=True,
        subclass_mode_data=True,
        save_config_kwargs={"overwrite": True},
        trainer_defaults=_trainer_defaults(),
        parser_kwargs={"parser_mode": "omegaconf", "exit_on_error": False},
        args=args,
        run=run,
        auto_configure_optimizers=False,
    )


def _one_line(msg: str) -> str:
    """jsonargparse explains a failed subclass union at length; keep the specific complaint."""
    msg = " ".join(msg.split())
    if "Problem with given class_path" in msg:
        msg = msg[msg.index("Problem with given class_path"):]
    elif "Errors: - " in msg:  # a constructor raised while jsonargparse instantiated a subclass
        msg = msg[msg.index("Errors: - ") + len("Errors: - "):]
    return msg.split(" - Expected a <class 'NoneType'>")[0]


def run_lightning_cli(args: list[str]) -> int:
    """Entry point used by :func:`sceneadapt.cli.main`; returns the process exit code."""
    from jsonargparse import ArgumentError

    warnings.filterwarnings("ignore", message=".*args parameter is intended to run from within Python.*")
    warnings.filterwarnings("ignore", message=".*isinstance\\(treespec, LeafSpec\\)` is deprecated.*")
    try:
        build_cli(args)
    except InputError:
        raise
    except (ArgumentError, ValueError) as e:
        if isinstance(e, ValueError) and "Does not validate against any of the Union subtypes" not in str(e):
            raise
        msg = _one_line(str(e))
        print(f"sceneadapt {args[0] if args else ''}: recipe error: {msg}", file=sys.stderr)
        return 2
    return 0
