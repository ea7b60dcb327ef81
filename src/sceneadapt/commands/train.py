"""``sceneadapt fit | validate | test | predict``: a stage trained, checked or sampled from a recipe, through
LightningCLI (:mod:`sceneadapt.training.cli`).

``--help`` is short (what the command does, examples with ``recipes/`` paths, where the settings are
documented); ``--help-all`` is LightningCLI's full option list. Without a recipe or model and data the
command says what to give in one line and exits 2.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence


class Subcommand(NamedTuple):
    """A LightningCLI subcommand: its one-line help and 2-3 examples."""

    help: str
    examples: tuple[str, ...]


DEMO_S0, DEMO_S1 = "runs/demo/stage0/checkpoints", "runs/demo/stage1_cakey/checkpoints"  # make demo's runs
SUBCOMMANDS: dict[str, Subcommand] = {
    "fit": Subcommand("train a stage from a recipe (0: text-to-motion, 1: inbetweening, 2: scene-aware)", (
        "sceneadapt fit -c recipes/demo/stage0_t2m.yaml --trainer.default_root_dir=runs/demo/stage0",
        "sceneadapt fit -c recipes/demo/stage1_cakey.yaml --trainer.max_steps=400   # on the recipe's base_ckpt (Stage 0)",
        "sceneadapt fit -c recipes/demo/stage0_t2m.yaml --trainer.default_root_dir=runs/demo/stage0 --ckpt_path last"
        "   # resume")),
    "validate": Subcommand("the validation losses of a trained stage on its recipe's val split", (
        f"sceneadapt validate -c recipes/demo/stage0_t2m.yaml --ckpt_path {DEMO_S0}/best.ckpt",
        f"sceneadapt validate -c recipes/demo/stage1_cakey.yaml --ckpt_path {DEMO_S1}/last.ckpt")),
    "test": Subcommand("the same losses on the recipe's test split", (
        f"sceneadapt test -c recipes/demo/stage0_t2m.yaml --ckpt_path {DEMO_S0}/best.ckpt",)),
    "predict": Subcommand("sample the recipe's data with a trained stage into <default_root_dir>/predictions/results.npz", (
        f"sceneadapt predict -c recipes/demo/stage0_t2m.yaml --ckpt_path {DEMO_S0}/last.ckpt "
        "--trainer.default_root_dir=runs/demo/stage0",
        f"sceneadapt predict -c recipes/demo/stage1_cakey.yaml --ckpt_path {DEMO_S1}/last.ckpt --model.init_args.sampling.steps=20")),
}

def short_help(name: str) -> str:
    """The ``--help`` text of subcommand ``name``."""
    sub = SUBCOMMANDS[name]
    examples = "\n".join(f"  {e}" for e in sub.examples)
    return f"""usage: sceneadapt {name} -c RECIPE [-c MORE.yaml] [--KEY=VALUE ...] [--ckpt_path PATH]

{sub.help}.
A recipe is a YAML file naming the model and data classes and their settings (recipes/).

examples:
{examples}

options:
  -c, --config RECIPE  a recipe; a later one overrides an earlier one
  --KEY=VALUE          any recipe key, e.g. --trainer.max_steps=2000 --model.init_args.optim.lr=1e-4
  --ckpt_path PATH     the checkpoint to start from (fit: `last` resumes the run in default_root_dir)
  --print_config       print the whole recipe after overrides and exit

a model's settings:  sceneadapt {name} --model.help TextToMotion | Inbetweening | SceneAware | CondMDI
a data module's:     sceneadapt {name} --data.help HumanML3DDataModule | SceneAdaptDataModule
LightningCLI's full option list (trainer, callbacks, loggers): sceneadapt {name} --help-all
"""


def run(name: str, argv: Sequence[str]) -> int:
    """``sceneadapt NAME ARGV...``: the short help, or LightningCLI (whose refusal of a run without a model and
    data names a recipe to give, :func:`~sceneadapt.training.cli.run_lightning_cli`)."""
    argv = list(argv)
    if "--help-all" in argv:
        argv = ["--help" if a == "--help-all" else a for a in argv]
    elif "-h" in argv or "--help" in argv:
        print(short_help(name), end="")
        return 0
    from sceneadapt.training.cli import run_lightning_cli

    return run_lightning_cli([name, *argv])
