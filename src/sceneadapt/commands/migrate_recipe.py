"""``sceneadapt migrate-recipe OLD.yaml [-o NEW.yaml]``: a recipe with the old flat model keys (and moved
class paths) rewritten as the current ones (:mod:`sceneadapt.stages.migrate`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sceneadapt.errors import InputError
from sceneadapt.stages.migrate import migrate_recipe


# --------------------------------------------------------------------------- sceneadapt migrate-recipe
def arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("recipe", help="a training recipe (or overlay) with the old flat model keys")
    p.add_argument("-o", "--out", help="where to write the converted recipe (default: print it)")
    p.add_argument("--stage", action="store_true",
                   help="treat an overlay without model.class_path as one for a sceneadapt stage")


def main(args: argparse.Namespace) -> int:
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
