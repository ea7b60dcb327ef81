"""Stage checkpoints without pickle: read, write, and rebuild the module a checkpoint describes.

A stage checkpoint is self-describing: ``hyper_parameters`` rebuild the module, the ``mean``/``std``
buffers travel in the state dict, so generation needs no dataset on disk. A checkpoint written by a fit
also records the precision it was trained in (``sceneadapt_precision``: the Lightning precision, the
machine, whether bf16 was native there; :func:`checkpoint_precision`); older files and imported weights
have none and load the same.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from sceneadapt.backbones.protocol import backbone_config, backbone_name
from sceneadapt.errors import InputError
from sceneadapt.precision import RECORD_KEY, training_record
from sceneadapt.stages.common import STAGES, MotionDiffusionModule
from sceneadapt.text.factory import text_encoder_dim


def read_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Load a Lightning checkpoint without pickle; bad files raise :class:`InputError`."""
    from sceneadapt.io import load_torch_file

    path = Path(path)
    ckpt = load_torch_file(path)
    if isinstance(ckpt, dict) and ckpt and all(isinstance(v, torch.Tensor) for v in ckpt.values()):
        raise InputError(path, f"is a bare state dict ({len(ckpt)} tensors), not a stage checkpoint: make one with "
                               "sceneadapt.stages.checkpoint.stage0_from_weights (docs/backbones.md)")
    if not isinstance(ckpt, dict) or "state_dict" not in ckpt or "hyper_parameters" not in ckpt:
        raise InputError(path, "not a sceneadapt/Lightning checkpoint (no state_dict / hyper_parameters)")
    return ckpt


def base_hparams(path: str | os.PathLike) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(checkpoint, hyperparameters)`` of the Stage 0 checkpoint an adaptation stage builds on; a
    checkpoint of another module (one's own LightningModule, a Stage 1/2 stage) is refused by name."""
    ckpt = read_checkpoint(path)
    hp = stage_hparams(ckpt, path)
    missing = [k for k in ("backbone", "text_encoder") if k not in hp]
    if missing:
        held = ckpt.get("sceneadapt_class") or ckpt["hyper_parameters"].get("_class_path") or "an unknown module"
        raise InputError(path, f"holds {held}, not a Stage 0 checkpoint (its hyperparameters lack {missing}); a model "
                               "of your own becomes one by `sceneadapt fit` with a backbone class_path, or by "
                               "stage0_from_weights (docs/backbones.md)")
    return ckpt, hp


def stage_hparams(ckpt: dict[str, Any], path: str | os.PathLike) -> dict[str, Any]:
    """A stage checkpoint's constructor arguments: LightningCLI's bookkeeping keys (``_class_path``,
    ``_instantiator``) left out, and the flat keys of checkpoints written before each part had its config
    moved into their sections (:mod:`sceneadapt.stages.migrate`)."""
    from sceneadapt.stages.migrate import migrate_init_args

    hp = {k: v for k, v in ckpt["hyper_parameters"].items() if not k.startswith("_")}
    return migrate_init_args(hp, where=f"{path}: hyper_parameters")[0]


def write_checkpoint(module: MotionDiffusionModule, path: str | os.PathLike, **extra: Any) -> Path:
    """Write ``module`` as a checkpoint :func:`load_stage` reads, without a Trainer (imported weights,
    a fresh model; a module that a Trainer fitted keeps that fit's precision record); ``extra`` entries
    are stored beside the state. Atomic."""
    from sceneadapt.io import atomic_path

    ckpt = {"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams),
            "sceneadapt_class": type(module).__name__,
            "sceneadapt_backbone": backbone_name(module.backbone_config)}
    if (trained_in := training_record(module._trainer)) is not None:  # a module written after its fit
        ckpt[RECORD_KEY] = trained_in
    ckpt.update(extra)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        torch.save(ckpt, tmp)
    return path


def checkpoint_precision(path: str | os.PathLike) -> dict[str, Any] | None:
    """The precision record of a stage checkpoint (:func:`sceneadapt.precision.training_record`), read
    memory-mapped; None for a file written without one."""
    from sceneadapt.io import load_torch_file

    ckpt = load_torch_file(path, mmap=True)
    record = ckpt.get(RECORD_KEY) if isinstance(ckpt, dict) else None
    return record if isinstance(record, dict) else None


def load_stage(path: str | os.PathLike, expected: type | tuple[type, ...] | None = None, **overrides: Any):
    """Rebuild a stage module from its checkpoint (eval mode, CPU).

    ``expected`` restricts the class (e.g. ``TextToMotion``); a checkpoint of another stage or model
    class raises :class:`InputError` naming both.
    """
    ckpt = read_checkpoint(path)
    hp = stage_hparams(ckpt, path)
    cls_name = ckpt.get("sceneadapt_class")
    cls = STAGES.get(str(cls_name)) if cls_name else None
    if cls is None:
        raise InputError(path, f"checkpoint is of model class {cls_name!r}, not a sceneadapt stage")
    if expected is not None and not issubclass(cls, expected):
        names = expected.__name__ if isinstance(expected, type) else " or ".join(e.__name__ for e in expected)
        raise InputError(path, f"checkpoint holds a {cls.__name__}, expected {names}")
    recorded = ckpt.get("sceneadapt_backbone")
    if recorded is not None and "backbone" in hp and backbone_name(backbone_config(hp["backbone"], f"{path}: backbone")) != recorded:
        raise InputError(path, f"records a {recorded} backbone but its hyperparameters build "
                               f"{backbone_name(backbone_config(hp['backbone']))}")
    if "text_encoder" in overrides:
        _check_text_width(path, ckpt, overrides["text_encoder"])
    hp.update(overrides)
    module = cls._from_checkpoint(hp, ckpt, Path(path))
    module.eval()
    return module


def use_text_encoder(module: MotionDiffusionModule, text_encoder: str) -> None:
    """Switch a loaded module's text encoder (built on first use) to one of the same width."""
    if text_encoder_dim(text_encoder) != module.text_dim:
        raise InputError(f"text_encoder={text_encoder}", f"gives {text_encoder_dim(text_encoder)}-d embeddings, "
                                                         f"the backbone takes {module.text_dim}-d")
    module.text_encoder_name, module._text_encoder = text_encoder, None


def _check_text_width(path, ckpt: dict[str, Any], text_encoder: str) -> None:
    """A text encoder given at load time must give the width the backbone's ``embed_text`` takes."""
    w = ckpt["state_dict"].get("backbone.embed_text.weight")
    if w is not None and text_encoder_dim(text_encoder) != w.shape[1]:
        raise InputError(path, f"text_encoder={text_encoder!r} gives {text_encoder_dim(text_encoder)}-d embeddings, "
                               f"this checkpoint's backbone takes {w.shape[1]}-d")


def stage0_from_weights(path: str | os.PathLike, backbone: Any, weights: str | os.PathLike | dict[str, torch.Tensor], *,
                        text_encoder: str, mean: Any, std: Any, **hparams: Any) -> Path:
    """Write a Stage 0 checkpoint of one's own trained backbone, for Stage 1/2, ``generate`` and ``evaluate``.

    ``backbone``: its ``{class_path, init_args}`` (or any ``backbone`` a stage takes); ``weights``: its
    state dict, or a ``.safetensors`` / ``torch.save`` file of one (read without pickle); ``mean``, ``std``
    ``(263,)``: the statistics its training data was normalised with; ``hparams``: the other
    :class:`~sceneadapt.stages.TextToMotion` arguments (``diffusion``, ``abs_root``, ...), which must be
    the ones it was trained under."""
    from sceneadapt.stages.t2m import TextToMotion

    state = weights if isinstance(weights, dict) else _weights_file(Path(weights))
    module = TextToMotion(text_encoder=text_encoder, backbone=backbone, **hparams)
    try:
        module.backbone.load_state_dict(state, strict=True)
    except RuntimeError as e:
        where = "weights" if isinstance(weights, dict) else weights
        raise InputError(where, f"do not fit {backbone_name(module.backbone_config)} ({str(e).splitlines()[0]})") from None
    for name, value in (("mean", mean), ("std", std)):
        value = torch.as_tensor(value, dtype=torch.float32)
        if value.shape != getattr(module, name).shape:
            raise InputError(name, f"must be {tuple(getattr(module, name).shape)}, got {tuple(value.shape)}")
        getattr(module, name).copy_(value)
    return write_checkpoint(module, path)


def _weights_file(path: Path) -> dict[str, torch.Tensor]:
    from sceneadapt.io import load_torch_file

    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        return load_file(str(path))
    state = load_torch_file(path, "state dict")
    state = state.get("state_dict", state) if isinstance(state, dict) else state
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise InputError(path, "is not a state dict (a mapping of parameter names to tensors)")
    return state
