"""Stage arguments as they were before each part had its own config (sceneadapt 0.1, issue 18), and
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

import argparse
import sys
from pathlib import Path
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
    model = recipe.get("model")
    if not isinstance(model, dict) or not isinstance(model.get("init_args"), dict):
        return recipe, []
    if stage is None:
        stage = is_stage_class(model.get("class_path"))
    if not stage:
        return recipe, []
    init_args, renamed = migrate_init_args(model["init_args"])
    return {**recipe, "model": {**model, "init_args": init_args}}, renamed


CONFIG_FLAGS = ("-c", "--config")


def migrate_cli_args(args: list[str], warn=None) -> list[str]:
    """LightningCLI arguments with old-key recipes replaced by their migrated text and old-key
    ``--model.init_args.OLD`` overrides renamed (one warning line per file/flag through ``warn``)."""
    import yaml

    warn = warn or (lambda s: print(s, file=sys.stderr))
    out, stage, i = [], None, 0
    while i < len(args):
        a = args[i]
        flag, value, joined = a, None, False
        if a in CONFIG_FLAGS and i + 1 < len(args):
            value = args[i + 1]
        elif a.startswith("--config="):
            flag, value, joined = "--config", a.split("=", 1)[1], True
        if value is not None and Path(value).is_file():
            try:
                recipe = yaml.safe_load(Path(value).read_text())
            except (OSError, yaml.YAMLError):
                recipe = None  # LightningCLI reports it
            if isinstance(recipe, dict):
                model = recipe.get("model") if isinstance(recipe.get("model"), dict) else {}
                if "class_path" in model:
                    stage = is_stage_class(model["class_path"])
                new, renamed = migrate_recipe(recipe, stage)
                if renamed:
                    warn(f"{value}: old recipe keys read as the new ones ({'; '.join(renamed)}); "
                         f"rewrite the file with `sceneadapt migrate-recipe {value}`")
                    value = yaml.safe_dump(new, sort_keys=False)
            out += [f"{flag}={value}"] if joined else [flag, value]
            i += 1 if joined else 2
            continue
        if a.startswith("--model.init_args.") and stage is not False:
            key, eq, rest = a[len("--model.init_args."):].partition("=")
            if key in LEGACY_KEYS:
                a = f"--model.init_args.{LEGACY_KEYS[key]}{eq}{rest}"
                warn(f"--model.init_args.{key} is now --model.init_args.{LEGACY_KEYS[key]}")
        out.append(a)
        i += 1
    return out


# --------------------------------------------------------------------------- sceneadapt migrate-recipe
def migrate_recipe_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("recipe", help="a training recipe (or overlay) with the old flat model keys")
    p.add_argument("-o", "--out", help="where to write the converted recipe (default: print it)")
    p.add_argument("--stage", action="store_true",
                   help="treat an overlay without model.class_path as one for a sceneadapt stage")


def migrate_recipe_main(args: argparse.Namespace) -> int:
    import yaml

    from sceneadapt.io import atomic_write

    path = Path(args.recipe)
    if not path.is_file():
        raise InputError(path, "recipe not found")
    try:
        recipe = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise InputError(path, f"not valid YAML ({' '.join(str(e).split())[:200]})") from None
    if not isinstance(recipe, dict):
        raise InputError(path, "a recipe must be a mapping of keys")
    new, renamed = migrate_recipe(recipe, True if args.stage else None)
    text = f"# converted from {path.name} by `sceneadapt migrate-recipe` (comments are not carried over)\n"
    text += yaml.safe_dump(new, sort_keys=False)
    for line in renamed:
        print(f"sceneadapt migrate-recipe: {line}", file=sys.stderr)
    if args.out:
        with atomic_write(Path(args.out), "w") as f:
            f.write(text)
    else:
        sys.stdout.write(text)
    return 0
