"""The ``sceneadapt`` console script.

``fit | validate | test | predict`` go to LightningCLI (omegaconf parser mode, subclass mode, so a
recipe names its model and data classes). Every other subcommand lives next to the code it drives:
``COMMANDS`` maps its name to ``"module:prefix"`` where the module defines ``<prefix>_arguments(parser)``
and ``<prefix>_main(args) -> int``. Bad input anywhere surfaces as :class:`~sceneadapt.errors.InputError`
and becomes one line on stderr with exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import Sequence

from sceneadapt.errors import InputError

LIGHTNING_SUBCOMMANDS = ("fit", "validate", "test", "predict")

# name -> (module, function prefix, one-line help)
COMMANDS: dict[str, tuple[str, str, str]] = {
    "import-bvh": ("sceneadapt.motion.bvh", "import_bvh", "BVH mocap -> HumanML3D new_joints/ + new_joint_vecs/"),
    "synth": ("sceneadapt.datamodules.synthetic.cli", "synth", "write the embedded procedural world (HumanML3D + TRUMANS layouts)"),
    "evalset": ("sceneadapt.eval.evalset", "evalset", "build the text-scene-start-pose evaluation set"),
    "import-mdm": ("sceneadapt.stages.import_mdm", "import_mdm", "MDM's released weights -> a Stage 0 checkpoint"),
    "generate": ("sceneadapt.stages.generate", "generate", "generate motion for a text (optionally in a scene)"),
    "evaluate": ("sceneadapt.eval.evaluate", "evaluate", "run methods over the evaluation set and write the report"),
    "export": ("sceneadapt.export.cli", "export", "export a saved sample to bvh | glb | mp4 | gif | npy"),
    "export-smpl": ("sceneadapt.export.smpl", "export_smpl", "fit an SMPL body (.npz model) to saved joints -> OBJ meshes"),
    "view": ("sceneadapt.export.viewer", "view", "write a self-contained HTML viewer for samples"),
}


def _run_lightning(argv: Sequence[str]) -> int:
    from sceneadapt.stages.lightning_cli import run_lightning_cli

    return run_lightning_cli(list(argv))


def _build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sceneadapt", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name in LIGHTNING_SUBCOMMANDS:
        sub.add_parser(name, help=f"LightningCLI {name} (see `sceneadapt {name} --help`)", add_help=False)
    for name, (_, _, help_) in COMMANDS.items():
        sub.add_parser(name, help=help_, add_help=False)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        _build_parser().print_help()
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    try:
        if name in LIGHTNING_SUBCOMMANDS:
            return _run_lightning(argv)
        if name not in COMMANDS:
            print(f"sceneadapt: unknown command {name!r} (try `sceneadapt --help`)", file=sys.stderr)
            return 2
        module, prefix, help_ = COMMANDS[name]
        mod = importlib.import_module(module)
        parser = argparse.ArgumentParser(prog=f"sceneadapt {name}", description=help_)
        getattr(mod, f"{prefix}_arguments")(parser)
        args = parser.parse_args(rest)
        return int(getattr(mod, f"{prefix}_main")(args) or 0)
    except InputError as e:
        print(f"sceneadapt {name}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"sceneadapt {name}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
