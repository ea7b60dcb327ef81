"""The backbone protocol: what a stage's denoising transformer provides, and how a recipe names one.

Every stage (``stages/``) and every sampler (``diffusion/``) reaches the network through one call,
``MotionDiffusionModule.predict_x0``, which calls::

    backbone(x_t, t, text_emb, pad_mask=pad_mask, uncond=uncond) -> out (B, T, nfeats)

- ``x_t (B, T, nfeats)`` float: the noisy motion, *normalised* features (HumanML3D's 263, z-scored by
  the data's mean/std, which the stage keeps in its ``mean``/``std`` buffers);
- ``t (B,)`` long: diffusion timesteps in ``[0, diffusion.steps)``;
- ``text_emb (B, text_dim)`` float: the frozen text encoder's embedding; the all-zero row is the null
  text (what the stages pass for "no caption");
- ``pad_mask (B, T)`` bool or None: True marks a padded frame, which no token may attend to; None means
  nothing is padded (a stage passes None when its ``mask_frames`` is off or no frame is padded);
- ``uncond``: False, True, or a ``(B,)`` bool tensor: the samples that must use the null text whatever
  ``text_emb`` holds (classifier-free guidance evaluates the unconditional term with it);
- ``out``: what the diffusion's parameterisation says the network predicts (``x0``: the clean motion;
  ``edm``: the preconditioned output), same shape as ``x_t``, finite.

In train mode the backbone itself drops the text for a share of the samples (classifier-free training,
MDM's ``cond_mask_prob``): :func:`~sceneadapt.backbones.null_text` does both that and ``uncond`` in one line. The adaptation
stages keep the backbone in eval mode, so no dropout of any kind happens there.

Besides the call, a backbone has ``nfeats``, ``text_dim`` and ``latent_dim`` attributes and a
``backbone_spec()`` giving the :class:`~sceneadapt.backbones.BackboneSpec` adapters hook by (its
``width`` is ``latent_dim``). A stage builds it as ``cls(nfeats=263, text_dim=<text encoder's width>,
**init_args)``; a recipe names it ``backbone: {class_path: my_pkg.MyModel, init_args: {...}}``, while
fields without a ``class_path`` are :class:`~sceneadapt.backbones.MDMConfig`'s (the default backbone).
Checkpoints store the same mapping in their hyperparameters, so ``load_stage`` rebuilds the class they
hold. docs/backbones.md walks through bringing one's own model.
"""

from __future__ import annotations

import importlib
import typing
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import torch
from torch import Tensor, nn

from sceneadapt.backbones.mdm import MDM, MDMConfig
from sceneadapt.backbones.spec import BackboneSpec
from sceneadapt.config import Config
from sceneadapt.errors import InputError

# class paths that name the default backbone (a recipe may spell it out)
MDM_PATHS = frozenset({"sceneadapt.backbones.MDM", "sceneadapt.backbones.mdm.MDM",
                       "sceneadapt.backbones.MDMConfig", "sceneadapt.backbones.mdm.MDMConfig"})


@runtime_checkable
class MotionBackbone(Protocol):
    """A denoising transformer the stages can train, adapt and sample (module docstring)."""

    nfeats: int
    text_dim: int
    latent_dim: int

    def backbone_spec(self) -> BackboneSpec: ...

    def __call__(self, x_t: Tensor, t: Tensor, text_emb: Tensor, pad_mask: Tensor | None = None,
                 uncond: bool | Tensor = False) -> Tensor: ...


@dataclass(frozen=True)
class BackboneClass(Config):
    """A backbone named by its import path: ``class_path`` (``"my_pkg.models.MyDenoiser"``) and the
    keyword arguments of its constructor besides ``nfeats`` and ``text_dim`` (JSON values)."""

    class_path: str
    init_args: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.class_path, str) or "." not in self.class_path:
            raise ValueError(f"backbone class_path must be 'package.module.Class', got {self.class_path!r}")
        if not isinstance(self.init_args, dict):
            raise ValueError(f"backbone init_args must be a mapping, got {type(self.init_args).__name__}")

    def resolve(self) -> type[nn.Module]:
        module_name, _, name = self.class_path.rpartition(".")
        try:
            cls = getattr(importlib.import_module(module_name), name)
        except (ImportError, AttributeError) as e:
            raise InputError("backbone.class_path", f"cannot import {self.class_path!r} ({e})") from None
        if not (isinstance(cls, type) and issubclass(cls, nn.Module)):
            raise InputError("backbone.class_path", f"{self.class_path!r} is not an nn.Module class")
        return cls


BackboneConfig = MDMConfig | BackboneClass


def backbone_config(value: Any, where: str = "backbone") -> BackboneConfig:
    """A stage's ``backbone`` argument as a config: an :class:`MDMConfig` or mapping of its fields (the
    default backbone), a :class:`BackboneClass` or ``{"class_path", "init_args"}`` mapping (a class path
    of MDM itself gives its :class:`MDMConfig`)."""
    if isinstance(value, BackboneClass) or (isinstance(value, dict) and "class_path" in value):
        ref = value.to_dict() if isinstance(value, BackboneClass) else dict(value)
        if ref.get("class_path") in MDM_PATHS:
            return MDMConfig.coerce(ref.get("init_args") or {}, where)
        return BackboneClass.coerce(ref, where)
    if isinstance(value, dict):  # a recipe's fields reach here unchecked when they fail MDMConfig's types
        _check_field_types(MDMConfig, value, where)
    return MDMConfig.coerce(value, where)


def _check_field_types(cls: type, fields: dict[str, Any], where: str) -> None:
    hints = typing.get_type_hints(cls)
    for name, value in fields.items():
        want = hints.get(name)
        if want not in (int, float, str, bool):
            continue
        ok = isinstance(value, want) and (want is bool or not isinstance(value, bool))
        if not ok and not (want is float and isinstance(value, int) and not isinstance(value, bool)):
            raise InputError(f"{where}.{name}", f"must be {want.__name__}, got {value!r}")


def build_backbone(config: BackboneConfig, *, nfeats: int, text_dim: int) -> nn.Module:
    """The backbone ``config`` names, for ``nfeats``-wide motion and ``text_dim``-wide text, checked
    against the protocol (:func:`check_backbone`)."""
    if isinstance(config, MDMConfig):
        return MDM(config, nfeats=nfeats, text_dim=text_dim)
    cls = config.resolve()
    try:
        model = cls(nfeats=nfeats, text_dim=text_dim, **config.init_args)
    except TypeError as e:
        raise InputError("backbone.init_args", f"{config.class_path}: {e}") from None
    check_backbone(model, nfeats=nfeats, text_dim=text_dim, where=config.class_path)
    guard = FusedPathOff()
    model.register_forward_pre_hook(guard.enter)
    model.register_forward_hook(guard.exit, always_call=True)
    return model


class FusedPathOff:
    """Keeps PyTorch's fused ``TransformerEncoderLayer`` inference path off for a backbone's calls: it
    never calls ``self_attn`` as a module (so hooks there would not fire), it fails under CPU bf16
    autocast, and it rounds differently from the module path, so a backbone with and without adapters
    would compute two functions. The adapters turn it off under their hooks; this does so always."""

    def __init__(self) -> None:
        self.saved: list[bool] = []

    def enter(self, module: nn.Module, args: Any) -> None:
        self.saved.append(torch.backends.mha.get_fastpath_enabled())
        torch.backends.mha.set_fastpath_enabled(False)

    def exit(self, module: nn.Module, args: Any, output: Any) -> None:
        if self.saved:
            torch.backends.mha.set_fastpath_enabled(self.saved.pop())


def check_backbone(model: nn.Module, *, nfeats: int, text_dim: int, where: str) -> None:
    """Refuse a module that lacks the protocol's attributes, or whose spec or widths disagree with it."""
    missing = [a for a in ("nfeats", "text_dim", "latent_dim", "backbone_spec") if not hasattr(model, a)]
    if missing:
        raise InputError(where, f"is not a motion backbone: it lacks {missing} (docs/backbones.md)")
    if (int(model.nfeats), int(model.text_dim)) != (nfeats, text_dim):
        raise InputError(where, f"was built for nfeats={model.nfeats}, text_dim={model.text_dim}; "
                                f"the stage gave {nfeats}, {text_dim}")
    spec = model.backbone_spec()
    if not isinstance(spec, BackboneSpec):
        raise InputError(where, f"backbone_spec() returned a {type(spec).__name__}, not a BackboneSpec")
    if spec.width != int(model.latent_dim):
        raise InputError(where, f"backbone_spec().width is {spec.width} but latent_dim is {model.latent_dim}")


def backbone_name(config: BackboneConfig) -> str:
    """The class a config builds, as a checkpoint records it."""
    return "sceneadapt.backbones.MDM" if isinstance(config, MDMConfig) else config.class_path
