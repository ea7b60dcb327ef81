"""``sceneadapt fit|validate|test|predict``: LightningCLI with the project's defaults.

- omegaconf parser mode and subclass mode: a recipe names ``model.class_path`` and
  ``data.class_path`` (see ``recipes/``), and ``${...}`` interpolation works inside recipes;
- the config is saved next to the logs, overwriting on a rerun (a rerun never aborts);
- checkpoints: ``last.ckpt`` plus the best by ``val/loss``; resume with ``--ckpt_path last``;
- ``predict`` writes ``<default_root_dir>/predictions/results.npz`` (:class:`MotionPredictionWriter`);
- CSV and TensorBoard loggers; Lightning's own progress bar and strategies (``--trainer.strategy=ddp``,
  ``--trainer.devices``, ``--trainer.num_nodes``);
- checkpoint files are written atomically (temp file + rename) by :class:`AtomicCheckpointIO`;
- a recipe with an unknown key or a wrong type gives jsonargparse's message as one line, exit 2;
- Lightning's lines a user cannot act on are left out (:mod:`sceneadapt.training.quiet`);
- ``trainer.precision`` defaults to the machine's choice (:func:`sceneadapt.precision.lightning_precision`
  of ``auto``): ``bf16-mixed`` where the GPU, or else the CPU, multiplies bf16 natively, ``32-true``
  elsewhere; a recipe or ``--trainer.precision`` that names one wins, except a bf16 one where bf16 is
  emulated (:func:`sceneadapt.precision.check_trainer_precision`: one line, exit 2, as ``--precision bf16``
  is for sampling); each checkpoint and adapter file records the precision its fit used.
"""

from __future__ import annotations

import re
import sys
import warnings
from pathlib import Path
from typing import Any

import torch
from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO
from lightning.pytorch import LightningDataModule, LightningModule
from lightning.pytorch.callbacks import ModelCheckpoint, RichProgressBar
from lightning.pytorch.cli import LightningCLI, SaveConfigCallback

from sceneadapt.errors import InputError
from sceneadapt.io import atomic_path, load_torch_file
from sceneadapt.precision import check_trainer_precision, lightning_precision
from sceneadapt.stages.migrate import is_stage_class, migrate_init_args
from sceneadapt.training.legacy_flags import migrate_cli_args
from sceneadapt.training.predict_writer import MotionPredictionWriter
from sceneadapt.training.quiet import FrozenPartsNote, one_line_warnings, quiet_lightning
from sceneadapt.training.resume import LOG_VERSION_KEY, ExactResume
from sceneadapt.training.step_log import StepLog
from sceneadapt.training.run_guard import ReleaseStartupLog, StartupLog, check_ckpt_path, check_run_config


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning checkpoints through temp file + rename, so a killed run never leaves a torn file."""

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options=None) -> None:
        with atomic_path(path) as tmp:
            torch.save(checkpoint, tmp)

    def load_checkpoint(self, path, map_location=None, weights_only=None) -> dict[str, Any]:
        # No pickle on any load path: every state we save is plain tensors/containers/primitives.
        # Loaded to CPU; Lightning moves the states onto the module's device as it restores them.
        return load_torch_file(path)


class LateSaveConfigCallback(SaveConfigCallback):
    """Writes ``config.yaml`` once set-up has passed (data, model, optimiser, restore), so a run
    refused during set-up (mismatched statistics or text encoder) leaves no file behind."""

    _stage: str | None = None

    def setup(self, trainer, pl_module, stage: str) -> None:
        self._stage = stage

    def _save(self, trainer, pl_module) -> None:
        if self._stage is not None:
            stage, self._stage = self._stage, None
            super().setup(trainer, pl_module, stage)

    on_fit_start = on_validation_start = on_test_start = on_predict_start = _save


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

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx: int) -> None:
        super().on_train_batch_end(trainer, pl_module, outputs, batch, batch_idx)
        if self.progress is not None and self.train_progress_bar_id is not None:  # the step count moves per batch
            self.progress.update(self.train_progress_bar_id, description=self._get_train_description(trainer.current_epoch))


class SceneAdaptCLI(LightningCLI):
    _resume_ckpt: dict | None = None

    def _parse_ckpt_path(self) -> None:
        # LightningCLI reads --ckpt_path's hyperparameters with a bare torch.load: read it ourselves,
        # without pickle, so a hostile, torn or missing file is one line naming it.
        sub = self.config.get("subcommand")
        if not sub:
            return
        ckpt_path = self.config[sub].get("ckpt_path")
        ckpt = check_ckpt_path(ckpt_path)
        resumed = ckpt
        if ckpt is None and ckpt_path == "last" and sub == "fit":
            last = Path(self.config[sub].trainer.get("default_root_dir") or ".") / "checkpoints" / "last.ckpt"
            resumed = check_ckpt_path(str(last)) if last.exists() else None
        self._resume_ckpt = resumed if sub == "fit" else None
        hparams = dict((ckpt or {}).get("hyper_parameters", {}))
        hparams.pop("_instantiator", None)
        if not hparams:
            return
        if is_stage_class(hparams.get("_class_path")):  # a checkpoint of 0.1 has flat stage keys
            hparams = {"_class_path": hparams["_class_path"], **migrate_init_args(hparams, f"{ckpt_path}: hyper_parameters")[0]}
        if "_class_path" in hparams:
            hparams = {"class_path": hparams.pop("_class_path"), "dict_kwargs": hparams}
        self.config = self.parser.parse_object({sub: {"model": hparams}}, self.config)

    def before_instantiate_classes(self) -> None:
        check_run_config(self.config[self.subcommand] if self.subcommand else self.config, self.subcommand or "")

    def instantiate_trainer(self, **kwargs: Any):
        # Default loggers: CSV and TensorBoard side by side under default_root_dir/logs, unless the
        # recipe names its own (``trainer.logger``) or turns logging off (``trainer.logger: false``).
        # A resumed fit continues the log version of the run it resumes (one version per run).
        cfg = self.config_init[self.subcommand]["trainer"] if self.subcommand else self.config_init["trainer"]
        if cfg.get("logger") in (None, True):
            from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger

            root = cfg.get("default_root_dir") or "."
            resumed = self._resume_ckpt or {}
            csv = CSVLogger(root, name="logs", version=resumed.get(LOG_VERSION_KEY))
            if LOG_VERSION_KEY in resumed:
                keep_rows_before(csv, int(resumed.get("global_step", 0)))
            cfg["logger"] = [csv, TensorBoardLogger(root, name="logs", version=csv.version)]
            # Lightning creates the loggers' folders at set-up; a run refused there removes them again
            version_dir = Path(root) / "logs" / f"version_{csv.version}"
            _NEW_DIRS.extend(p for p in (version_dir, version_dir.parent, Path(root)) if not p.exists())
        trainer = super().instantiate_trainer(**kwargs)
        check_trainer_precision(trainer.precision, trainer.strategy.root_device)  # before anything is written
        for i, cb in enumerate(trainer.callbacks):  # Lightning's default bar -> one that reads right
            if type(cb) is RichProgressBar:
                trainer.callbacks[i] = StepProgressBar()
        # Checkpoints at a fixed place, <default_root_dir>/checkpoints/{last,best}.ckpt, so that the next
        # stage's recipe can name its base and `--ckpt_path last` resumes whatever the logger version.
        for cb in trainer.checkpoint_callbacks:
            if getattr(cb, "dirpath", None) is None:
                cb.dirpath = str(Path(trainer.default_root_dir) / "checkpoints")
        return trainer


_NEW_DIRS: list[Path] = []  # folders this command's loggers will create (deepest first)


def _remove_new_dirs() -> None:
    import shutil

    for i, folder in enumerate(_NEW_DIRS):
        if i == 0:
            shutil.rmtree(folder, ignore_errors=True)
        else:
            try:
                folder.rmdir()
            except OSError:
                pass


def keep_rows_before(csv_logger, step: int) -> None:
    """A resumed run logs into the same version: keep the metrics rows logged before ``step`` (the
    checkpoint's), drop the ones the killed run logged after it (they are logged again)."""
    import csv as csv_module

    path = Path(csv_logger.log_dir) / "metrics.csv"
    if not path.is_file():
        return
    with open(path, newline="") as f:
        reader = csv_module.DictReader(f)
        header, rows = reader.fieldnames or [], [r for r in reader if r.get("step", "") and int(r["step"]) < step]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "logs directory is not empty": it is ours, kept on purpose
        writer = csv_logger.experiment  # the writer clears the version's metrics.csv as it starts
    writer.metrics_keys = list(header)
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        out = csv_module.DictWriter(f, fieldnames=header)
        out.writeheader()
        out.writerows(rows)


def _trainer_defaults() -> dict[str, Any]:
    device = "cuda" if torch.cuda.is_available() else "cpu"  # where Lightning's "auto" accelerator trains
    return {
        "precision": lightning_precision("auto", device),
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
            ExactResume(),
            ReleaseStartupLog(),
            FrozenPartsNote(),  # no "modules in eval mode" warning for a backbone frozen by design
            StepLog(),  # progress lines when the bar is off (a log file, make demo)
            MotionPredictionWriter(),  # `predict` writes <default_root_dir>/predictions/results.npz
        ],
        "plugins": [{"class_path": "sceneadapt.training.cli.AtomicCheckpointIO"}],
    }


def build_cli(args: list[str], run: bool = True) -> LightningCLI:
    return SceneAdaptCLI(
        LightningModule,
        LightningDataModule,
        subclass_mode_model=True,
        subclass_mode_data=True,
        save_config_callback=LateSaveConfigCallback,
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


NO_RECIPE = "no model and data: give a recipe, e.g. -c recipes/demo/stage0_t2m.yaml (see --help)"


def run_lightning_cli(args: list[str]) -> int:
    """Entry point used by :func:`sceneadapt.commands.main`; returns the process exit code."""
    from jsonargparse import ArgumentError

    warnings.filterwarnings("ignore", message=".*args parameter is intended to run from within Python.*")
    warnings.filterwarnings("ignore", message=".*isinstance\\(treespec, LeafSpec\\)` is deprecated.*")
    quiet_lightning()  # Lightning's lines a user cannot act on (training/quiet.py)
    one_line_warnings(args[0] if args else "fit")
    _NEW_DIRS.clear()
    args = migrate_cli_args(list(args), lambda s: print(f"sceneadapt {args[0] if args else ''}: {s}", file=sys.stderr))
    try:
        with StartupLog():
            build_cli(args)
    except InputError:
        _remove_new_dirs()
        raise
    except (ArgumentError, ValueError) as e:
        if isinstance(e, ValueError) and "Does not validate against any of the Union subtypes" not in str(e):
            raise
        _remove_new_dirs()
        msg = _one_line(str(e))
        if re.search(r"arguments are required: \w+\.(data|model)", msg):  # nothing says what to train
            print(f"sceneadapt {args[0] if args else ''}: error: {NO_RECIPE}", file=sys.stderr)
        else:
            print(f"sceneadapt {args[0] if args else ''}: recipe error: {msg}", file=sys.stderr)
        return 2
    return 0
