"""Adapter files: ``<name>.safetensors`` + ``<name>.adapter_config.json`` (docs/architecture.md, "Adapter files").

The safetensors file holds every tensor under a prefix per kind (``cakey.3.modulator.0.weight``,
``sceneco.``, ``lora.``) and per extra module (``scene_encoder.``); its header metadata holds the
whole config as JSON under ``sceneadapt.adapter_config``, so the file is self-contained and can never
disagree with its tensors. The sibling JSON holds the same config for people to read (PEFT habit);
when present at load time it must match the metadata. The config names the kinds and their
configs, the spec, extra modules (class + config) and the backbone signature (block count, width,
layout, prefix tokens, sceneadapt version) and which backbone the adapters were trained on:
``backbone.shape_sha256`` hashes the spec and every parameter/buffer name and shape of the model
(:func:`backbone_fingerprint`; a file loaded onto a backbone of another shape is refused), and
``backbone.checkpoint_sha256``, when the stage knows its base checkpoint, hashes that file (another
checkpoint of the same shape only warns: fine-tuned bases are legitimate). When the caller gives one,
it also holds the base denoiser's signature (its parameterisation: adapters learnt against an
x0-predicting base do not fit a preconditioned one of the same shape; files without it came from x0
bases, the only kind there was). ``training.precision``, when the file was written by a fit, records the
precision it was trained in (:func:`adapter_precision`). Both files are written atomically; nothing is
pickled.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from pathlib import Path
from typing import Any, Mapping

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save_file
from torch import Tensor, nn

from sceneadapt._version import __version__
from sceneadapt.adapters.base import get_adapter_kind
from sceneadapt.adapters.inject import AdapterHandle, _model_dtype_device, inject, match_blocks
from sceneadapt.backbones.spec import BackboneSpec
from sceneadapt.errors import InputError
from sceneadapt.io import atomic_path, atomic_write, file_sha256
from sceneadapt.scene.encoders import DEFAULT_SCENE_ENCODER, SCENE_ENCODERS, get_scene_encoder, scene_encoder_entry

META_KEY = "sceneadapt.adapter_config"
FORMAT = "sceneadapt-adapters/1"
LEGACY_DENOISER = {"parameterisation": "x0"}  # what a file without a "denoiser" entry was trained on


def config_path(path: str | os.PathLike) -> Path:
    """The sibling JSON of an adapter file: ``run/stage1.safetensors`` -> ``run/stage1.adapter_config.json``."""
    p = Path(path)
    return p.with_name(p.name.removesuffix(".safetensors") + ".adapter_config.json")


def backbone_signature(spec: BackboneSpec, num_blocks: int) -> dict[str, Any]:
    return {"num_blocks": num_blocks, "width": spec.width, "layout": spec.layout, "prefix_tokens": spec.prefix_tokens}


def backbone_fingerprint(model: nn.Module, spec: BackboneSpec) -> str:
    """SHA-256 of the spec and of every parameter/buffer name and shape of ``model`` (not the values)."""
    shapes = sorted((k, list(v.shape)) for k, v in model.state_dict().items())
    text = json.dumps({"spec": spec.to_dict(), "tensors": shapes}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def adapter_tensors(handle: AdapterHandle, extra_modules: Mapping[str, nn.Module] | None = None) -> dict[str, Tensor]:
    """Every tensor to save, keyed ``<kind or extra>.<parameter path>``."""
    out: dict[str, Tensor] = {}
    for kind, layers in handle.layers.items():
        out.update({f"{kind}.{k}": v for k, v in layers.state_dict().items()})
    for name, mod in {**dict(handle.extras.items()), **(extra_modules or {})}.items():
        out.update({f"{name}.{k}": v for k, v in mod.state_dict().items()})
    return out


def save_adapters(
    handle: AdapterHandle, path: str | os.PathLike, extra_modules: Mapping[str, nn.Module] | None = None,
    *, base_checkpoint: str | os.PathLike | None = None, denoiser: Mapping[str, Any] | None = None,
    training: Mapping[str, Any] | None = None, sampling: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``handle``'s adapters (and ``handle.extras`` + ``extra_modules``) to ``path``; returns it.
    ``denoiser`` is the base's parameterisation signature, checked by :func:`load_adapters`.
    ``training``: how the adapters were trained, as JSON (e.g. the stage's ``keyframe_stride``, the
    ``precision`` record of its fit), for readers that compare files (an evaluation tells a stride ablation by it); not checked on load.
    ``sampling``: the stage's sampling defaults (a ``SamplingConfig`` as a dict: guidance weights, interval,
    sampler), so a model rebuilt from the file samples as its recipe says; not checked on load.

    ``base_checkpoint``: the file the backbone's weights came from, recorded by its SHA-256.

    An extra module is rebuilt at load time when it is a registered scene encoder
    (:mod:`sceneadapt.scene.encoders`: ``VoxelViT`` or one registered by the module the file names);
    otherwise pass an instance to :func:`load_adapters`.
    """
    path = Path(path)
    if path.suffix != ".safetensors":
        raise InputError(path, "adapter files must end in .safetensors")
    extras = {**dict(handle.extras.items()), **(extra_modules or {})}
    clash = set(extras) & set(handle.layers)
    if clash:
        raise ValueError(f"extra module names {sorted(clash)} clash with adapter kinds")
    config = {
        "format": FORMAT,
        "sceneadapt_version": __version__,
        "kinds": list(handle.layers.keys()),
        "configs": {k: handle.configs[k].to_dict() for k in handle.layers},
        "spec": handle.spec.to_dict(),
        "signature": backbone_signature(handle.spec, handle.num_blocks),
        "backbone": {
            "class": type(handle.model).__name__,
            "shape_sha256": backbone_fingerprint(handle.model, handle.spec),
            "checkpoint_sha256": file_sha256(base_checkpoint) if base_checkpoint is not None else None,
        },
        "extra_modules": {name: _extra_record(m) for name, m in extras.items()},
    }
    if denoiser is not None:
        config["denoiser"] = dict(denoiser)
    if training is not None:
        config["training"] = dict(training)
    if sampling is not None:
        config["sampling"] = dict(sampling)
    text = json.dumps(config, indent=2, sort_keys=True)
    tensors = {k: v.detach().contiguous().cpu() for k, v in adapter_tensors(handle, extra_modules).items()}
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata={META_KEY: text})
    with atomic_write(config_path(path), "w") as f:
        f.write(text + "\n")
    return path


def adapter_precision(config: Mapping[str, Any]) -> dict[str, Any] | None:
    """The precision an adapter file's ``config`` records it was trained in (``training.precision``:
    :func:`sceneadapt.precision.training_record`); None for a file written without one."""
    record = (config.get("training") or {}).get("precision")
    return record if isinstance(record, dict) else None


def read_adapter_config(path: str | os.PathLike) -> dict[str, Any]:
    """The config stored in an adapter file's header (checked against the sibling JSON if present)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "adapter file not found")
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
    except (SafetensorError, OSError, ValueError) as e:
        raise InputError(path, f"not a valid safetensors file (truncated or corrupt header: {e})") from None
    if META_KEY not in meta:
        raise InputError(path, f"is not a sceneadapt adapter file (no {META_KEY!r} in its metadata)")
    try:
        config = json.loads(meta[META_KEY])
    except json.JSONDecodeError as e:
        raise InputError(path, f"adapter config in the header is not valid JSON ({e})") from None
    sib = config_path(path)
    if sib.is_file():
        try:
            side = json.loads(sib.read_text())
        except json.JSONDecodeError as e:
            raise InputError(sib, f"not valid JSON ({e})") from None
        if side != config:
            raise InputError(sib, f"disagrees with the config stored in {path.name}; delete or fix the stale JSON")
    for key in ("kinds", "configs", "spec", "signature"):
        if key not in config:
            raise InputError(path, f"adapter config lacks {key!r}")
    return config


def load_adapters(
    model: nn.Module,
    path: str | os.PathLike,
    spec: BackboneSpec | None = None,
    extra_modules: Mapping[str, nn.Module] | None = None,
    *,
    base_checkpoint: str | os.PathLike | None = None,
    denoiser: Mapping[str, Any] | None = None,
) -> AdapterHandle:
    """Rebuild the adapters of ``path`` on ``model`` and load their weights.

    ``spec`` defaults to the one the file stores. Refuses (with :class:`InputError` naming both
    sides) a backbone signature or shape fingerprint that differs from the file's, a base ``denoiser``
    signature (when given) other than the file's, an unknown adapter kind, missing or unexpected
    tensors, and a wrong dtype or shape; warns when ``base_checkpoint`` is not the checkpoint the file
    records.
    Extra modules are loaded into the given instances or rebuilt; they end up in ``handle.extras``.
    """
    path = Path(path)
    config = read_adapter_config(path)
    if spec is None:
        try:
            spec = BackboneSpec.from_dict(config["spec"])
        except (TypeError, ValueError) as e:
            raise InputError(path, f"bad stored spec ({e})") from None
    kinds = {}
    for kind in config["kinds"]:
        entry = get_adapter_kind(kind, where=str(path))
        try:
            kinds[kind] = entry.config_cls.from_dict(config["configs"][kind])
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(path, f"bad {kind!r} config ({e})") from None
    ours = backbone_signature(spec, len(match_blocks(model, spec)))
    theirs = config["signature"]
    differs = [f"{k} {theirs.get(k)} in the file, {v} here" for k, v in ours.items() if theirs.get(k) != v]
    if differs:
        raise InputError(path, f"backbone signature mismatch: {'; '.join(differs)}")
    _check_backbone(path, config.get("backbone") or {}, model, spec, base_checkpoint, config.get("spec"))
    check_denoiser(path, config, denoiser)
    handle = inject(model, spec, kinds)
    try:
        device = _model_dtype_device(model)[1]
        for name, mod in _extras_for(path, config, extra_modules).items():
            handle.attach_extra(name, mod.to(device=device))
        _load_tensors(path, handle)
    except BaseException:
        handle.remove()
        raise
    return handle


def _check_backbone(path: Path, recorded: Mapping[str, Any], model: nn.Module, spec: BackboneSpec,
                    base_checkpoint: str | os.PathLike | None, stored_spec: Mapping[str, Any] | None = None) -> None:
    """The file's record of its backbone against this one (files without a record pass)."""
    theirs = recorded.get("shape_sha256")
    if theirs is not None:
        ours = backbone_fingerprint(model, spec)
        if ours != theirs:
            differs = [f"{k} {v!r} in the file, {getattr(spec, k)!r} here" for k, v in (stored_spec or {}).items()
                       if k in ("blocks", "hook") and getattr(spec, k) != v]
            if recorded.get("class") not in (None, type(model).__name__):
                differs.insert(0, f"class {recorded['class']} in the file, {type(model).__name__} here")
            differs = differs or [f"the same blocks, width and layout, but other parameter names or shapes in this "
                                  f"{type(model).__name__} (shape fingerprint {ours[:12]}, the file's {theirs[:12]})"]
            raise InputError(path, f"trained on another backbone: {'; '.join(differs)}")
    want = recorded.get("checkpoint_sha256")
    if want is not None and base_checkpoint is not None and file_sha256(base_checkpoint) != want:
        warnings.warn(f"{path}: trained on a checkpoint with SHA-256 {want[:12]}, loaded onto {base_checkpoint} "
                      "(another file); outputs differ from the training run's", stacklevel=3)


def check_denoiser(path: str | os.PathLike, config: Mapping[str, Any], denoiser: Mapping[str, Any] | None) -> None:
    """Refuse an adapter file whose base denoiser signature differs from ``denoiser`` (None: no check)."""
    if denoiser is None:
        return
    theirs = dict(config.get("denoiser") or LEGACY_DENOISER)
    if theirs != dict(denoiser):
        raise InputError(path, f"adapters were trained on a base denoiser with {theirs}, this base has {dict(denoiser)}")


def _extras_for(path: Path, config: dict[str, Any], given: Mapping[str, nn.Module] | None) -> dict[str, nn.Module]:
    given = dict(given or {})
    stored = config.get("extra_modules", {})
    unknown = sorted(set(given) - set(stored))
    if unknown:
        raise InputError(path, f"holds no extra modules {unknown} (it holds {sorted(stored) or 'none'})")
    out: dict[str, nn.Module] = {}
    for name, info in stored.items():
        if name in given:
            out[name] = given[name]
            continue
        known = info.get("class") in SCENE_ENCODERS or info.get("module")
        if not known or info.get("config") is None:
            raise InputError(path, f"holds {name!r} ({info.get('class')}); pass extra_modules={{{name!r}: module}} to load it")
        entry = get_scene_encoder(str(info["class"]), str(path), info.get("module"))
        try:
            out[name] = entry.module_cls(entry.saved_config(info["config"]))
        except (KeyError, TypeError, ValueError) as e:  # e.g. an option this version does not know
            raise InputError(path, f"bad {name!r} config ({e})") from None
    return out


def _extra_record(module: nn.Module) -> dict[str, Any]:
    """An extra module as its file records it: a registered scene encoder by its name and the module that
    registers it (old files, and the voxel ViT, have no ``module``), anything else by its class name."""
    entry = scene_encoder_entry(module)
    config = module.to_config() if hasattr(module, "to_config") else None
    if entry is None:
        return {"class": type(module).__name__, "config": config}
    if entry.name == DEFAULT_SCENE_ENCODER:
        return {"class": entry.name, "config": config}
    return {"class": entry.name, "config": config, "module": entry.module}


def _load_tensors(path: Path, handle: AdapterHandle) -> None:
    expected = adapter_tensors(handle)
    try:
        with safe_open(str(path), framework="pt") as f:
            keys = set(f.keys())
            missing, unexpected = sorted(set(expected) - keys), sorted(keys - set(expected))
            if missing or unexpected:
                raise InputError(
                    path, f"tensors do not match the adapters: missing {missing[:8]}{'...' if len(missing) > 8 else ''}, "
                    f"unexpected {unexpected[:8]}{'...' if len(unexpected) > 8 else ''}"
                )
            loaded = {}
            for k in sorted(keys):
                v = f.get_tensor(k)
                want = expected[k]
                if v.dtype != want.dtype or v.shape != want.shape:
                    raise InputError(path, f"tensor {k!r} is {v.dtype} {tuple(v.shape)}, the adapter expects {want.dtype} {tuple(want.shape)}")
                loaded[k] = v
    except (SafetensorError, OSError) as e:
        raise InputError(path, f"not a valid safetensors file ({e})") from None
    with torch.no_grad():
        for k, v in loaded.items():
            expected[k].copy_(v)
