"""The ``sceneadapt`` console script.

``fit | validate | test | predict`` go to LightningCLI (omegaconf parser mode, subclass mode, so a
recipe names its model and data classes) through :mod:`sceneadapt.commands.train`, which gives them a
short ``--help``. Every other subcommand is a module of this package,
registered in :data:`COMMANDS`, that defines ``arguments(parser)`` and ``main(args) -> int``. Bad input
anywhere surfaces as :class:`~sceneadapt.errors.InputError` and becomes one line on stderr with exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import NamedTuple, Sequence

from sceneadapt._version import __version__
from sceneadapt.checks import OneLineArgumentParser, join_negative_values
from sceneadapt.commands.train import SUBCOMMANDS as LIGHTNING_COMMANDS
from sceneadapt.errors import InputError

LIGHTNING_SUBCOMMANDS = tuple(LIGHTNING_COMMANDS)

class Command(NamedTuple):
    """A subcommand: ``sceneadapt.commands.<module>`` defines ``arguments(parser)`` and ``main(args) -> int``."""

    module: str
    help: str
    example: str


# the one table of subcommands (besides LightningCLI's); the example is shown under each one's --help
COMMANDS: dict[str, Command] = {
    "import-bvh": Command("import_bvh", "BVH mocap -> HumanML3D new_joints/ + new_joint_vecs/",
                          "sceneadapt import-bvh my_clip.bvh my_hml3d/"),
    "synth": Command("synth", "write the embedded procedural world (HumanML3D + TRUMANS layouts)",
                     "sceneadapt synth data/world --seed 0 --size full"),
    "evalset": Command("evalset", "build the text-scene-start-pose evaluation set",
                       "sceneadapt evalset --world data/world --out runs/demo/evalset.json"),
    "import-mdm": Command("import_mdm", "MDM's released weights -> a Stage 0 checkpoint",
                          "sceneadapt import-mdm model000475000.pt --clip clip-vit-base-patch32 --stats HumanML3D "
                          "--out stage0_mdm.ckpt"),
    "generate": Command("generate", "generate motion for a text (optionally in a scene)",
                        'sceneadapt generate --ckpt stage0.ckpt --text "a person walks in a circle" --seconds 6 --num 3 '
                        "--out out/\n  sceneadapt generate --ckpt stage0.ckpt --prompts prompts.txt --repetitions 3 --out out/"),
    "evaluate": Command("evaluate", "run methods over the evaluation set and write the report",
                        "sceneadapt evaluate -c recipes/eval/demo.yaml"),
    "export": Command("export", "export a saved sample to bvh | glb | mp4 | gif | npy",
                      "sceneadapt export out/sample00_joints.npy --to glb --scene room.glb"),
    "export-smpl": Command("export_smpl", "fit an SMPL body (.npz model) to saved joints -> OBJ meshes",
                           "sceneadapt export-smpl out/sample00_joints.npy --body-model SMPL_NEUTRAL.npz --out out/body00/"),
    "view": Command("view", "write a self-contained HTML viewer for samples",
                    "sceneadapt view out_ws0/ out_ws05/ -o compare.html"),
    "migrate-recipe": Command("migrate_recipe",
                              "rewrite a training recipe's old flat model keys (sceneco_heads, lr, ...) as the new ones",
                              "sceneadapt migrate-recipe old/stage2_sceneco.yaml -o recipes/my_stage2.yaml"),
}


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Defaults after each option's help (unless it names its default, or there is none to show);
    descriptions and examples printed as written."""

    def _get_help_string(self, action: argparse.Action) -> str:
        help_ = action.help or ""
        if "default" in help_.lower() or action.default in (None, False, argparse.SUPPRESS):
            return help_
        return super()._get_help_string(action)


def _build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sceneadapt", formatter_class=HelpFormatter,
        description="Make any text-to-motion diffusion transformer scene-aware (SceneAdapt).",
        epilog="examples:\n  sceneadapt fit -c recipes/demo/stage0_t2m.yaml\n"
               '  sceneadapt generate --ckpt stage0.ckpt --text "a person walks" --out out/\n'
               "run `sceneadapt COMMAND --help` for a command's options.",
    )
    p.add_argument("-V", "--version", action="version", version=f"sceneadapt {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name in LIGHTNING_SUBCOMMANDS:
        sub.add_parser(name, help=LIGHTNING_COMMANDS[name].help, add_help=False)
    for name, command in COMMANDS.items():
        sub.add_parser(name, help=command.help, add_help=False)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("-V", "--version"):
        print(f"sceneadapt {__version__}")
        return 0
    if not argv or argv[0] in ("-h", "--help"):
        _build_parser().print_help()
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    try:
        if name in LIGHTNING_SUBCOMMANDS:
            from sceneadapt.commands.train import run

            return run(name, rest)
        if name not in COMMANDS:
            print(f"sceneadapt: unknown command {name!r} (try `sceneadapt --help`)", file=sys.stderr)
            return 2
        command = COMMANDS[name]
        mod = importlib.import_module(f"sceneadapt.commands.{command.module}")
        parser = OneLineArgumentParser(prog=f"sceneadapt {name}", description=command.help, formatter_class=HelpFormatter)
        mod.arguments(parser)
        if not parser.epilog:
            parser.epilog = f"example:\n  {command.example}"
        args = parser.parse_args(join_negative_values(parser, rest))
        return int(mod.main(args) or 0)
    except InputError as e:
        print(f"sceneadapt {name}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"sceneadapt {name}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
