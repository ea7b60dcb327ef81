"""Stage arguments as they were before each part had its own config (sceneadapt 0.1), and
their migration: the flat keyword ``sceneco_heads`` is now ``sceneco.heads``, ``lr`` is ``optim.lr``,
and so on (:data:`LEGACY_KEYS`, one table for every stage: no flat name meant two things).

Where it applies (docs/architecture.md, "Configs"):

- checkpoints written by 0.1 (their ``hyper_parameters`` are flat): :func:`load_stage`, the base
  checkpoint of Stages 1 and 2 and ``--ckpt_path`` resumption read them through :func:`migrate_init_args`;
- recipes and ``--model.init_args.OLD=...`` overrides: ``sceneadapt fit|validate|test|predict`` reads
  them as the new keys, with one warning line naming each rename (:func:`migrate_cli_args`);
- ``sceneadapt migrate-recipe OLD.yaml [-o NEW.yaml]`` rewrites a recipe file with the new keys.
"""

from __future__ import annotations

from typing import Any

from sceneadapt.errors import InputError

# old flat key -> new dotted key under the stage's init_args
LEGACY_KEYS: dict[str, str] = {
    **{k: f"backbone.{k}" for k in ("latent_dim", "num_layers", "num_heads", "ff_size", "dropout", "cond_mask_prob")},
    "diffusion_steps": "diffusion.steps", "noise_schedule": "diffusion.noise_schedule",
    "parameterisation": "diffusion.parameterisation", "sigma_data": "diffusion.sigma_data",
    "lambda_joints": "losses.lambda_joints", "lambda_vel": "losses.lambda_vel",
    "lr": "optim.lr", "weight_decay": "optim.weight_decay", "lr_warmup_steps": "optim.warmup_steps",
    "lr_decay": "optim.decay",
    "guidance": "sampling.w_t", "scene_guidance": "sampling.w_s", "sample_steps": "sampling.steps",
    "sampler": "sampling.sampler",
    **{k: f"cakey.{k}" for k in ("sparse", "adaptive", "time_embedding", "modulator")},
    "lora_rank": "lora.rank", "lora_alpha": "lora.alpha",
    "scene_tokens": "sceneco.scene_tokens", "sceneco_heads": "sceneco.heads", "mask_text_token": "sceneco.mask_text_token",
    "vit_width": "vit.width", "vit_depth": "vit.depth", "vit_heads": "vit.heads", "patch_size": "vit.patch_size",
    "grid_size": "vit.grid_size", "grid_channels": "vit.in_channels",
}
STAGE_CLASSES = ("TextToMotion", "Inbetweening", "SceneAware")
# classes a recipe may name by their former module
MOVED_CLASSES: dict[str, str] = {"sceneadapt.stages.FineTune": "sceneadapt.training.FineTune"}


def is_stage_class(class_path: Any) -> bool:
    return isinstance(class_path, str) and class_path.rsplit(".", 1)[-1] in STAGE_CLASSES


def migrate_init_args(init_args: dict[str, Any], where: str = "model.init_args") -> tuple[dict[str, Any], list[str]]:
    """``(new init_args, ["old -> new", ...])``: every flat key of :data:`LEGACY_KEYS` moved under its
    section (a section given as well must not set the same field)."""
    out: dict[str, Any] = {k: (dict(v) if isinstance(v, dict) else v) for k, v in init_args.items() if k not in LEGACY_KEYS}
    renamed = []
    for old, value in init_args.items():
        if old not in LEGACY_KEYS:
            continue
        section, field = LEGACY_KEYS[old].split(".")
        target = out.setdefault(section, {})
        if not isinstance(target, dict):
            raise InputError(f"{where}.{section}", f"is not a mapping, so the old key {old!r} cannot move into it")
        if field in target and target[field] != value:
            raise InputError(f"{where}.{old}", f"conflicts with {where}.{section}.{field} (the old key's new name)")
        target[field] = value
        renamed.append(f"{where}.{old} -> {where}.{LEGACY_KEYS[old]}")
    return out, renamed


def migrate_recipe(recipe: dict[str, Any], stage: bool | None = None) -> tuple[dict[str, Any], list[str]]:
    """A training recipe (or an overlay: ``stage`` says whether the model it overlays is a stage, None:
    decide from its own ``model.class_path``) with its model keys migrated."""
    recipe, moved = _move_classes(recipe)
    model = recipe.get("model")
    if not isinstance(model, dict) or not isinstance(model.get("init_args"), dict):
        return recipe, moved
    if stage is None:
        stage = is_stage_class(model.get("class_path"))
    if not stage:
        return recipe, moved
    init_args, renamed = migrate_init_args(model["init_args"])
    return {**recipe, "model": {**model, "init_args": init_args}}, moved + renamed


def _move_classes(node: Any) -> tuple[Any, list[str]]:
    """``node`` with every ``class_path`` of :data:`MOVED_CLASSES` renamed, and the renames."""
    if isinstance(node, list):
        pairs = [_move_classes(v) for v in node]
        return [v for v, _ in pairs], [r for _, rs in pairs for r in rs]
    if not isinstance(node, dict):
        return node, []
    out, renamed = {}, []
    for k, v in node.items():
        if k == "class_path" and v in MOVED_CLASSES:
            out[k] = MOVED_CLASSES[v]
            renamed.append(f"{v} -> {MOVED_CLASSES[v]}")
        else:
            out[k], rs = _move_classes(v)
            renamed += rs
    return out, renamed


