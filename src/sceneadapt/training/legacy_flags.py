"""Old flat model keys on the LightningCLI command line: a recipe file given with ``-c`` is read through
:func:`~sceneadapt.stages.migrate.migrate_recipe`, and ``--model.init_args.OLD=...`` is renamed, each with one warning line.
"""

from __future__ import annotations

import sys
from pathlib import Path

from sceneadapt.stages.migrate import LEGACY_KEYS, is_stage_class, migrate_recipe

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
