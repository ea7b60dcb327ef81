"""The CLI as a new user meets it: --version, help with defaults and an example per command, quiet
model loads, and a training bar that reads right for step-budgeted runs."""

from __future__ import annotations

import argparse
import importlib
from pathlib import Path

import pytest
import yaml

from sceneadapt import __version__
from sceneadapt.commands import COMMANDS, HelpFormatter, main


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"sceneadapt {__version__}"


def test_top_level_help_is_plain_text(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "``" not in out and "examples:" in out and "--version" in out
    assert all(name in out for name in COMMANDS)


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_each_command_shows_defaults_and_an_example(name, capsys):
    parser = argparse.ArgumentParser(prog=f"sceneadapt {name}", formatter_class=HelpFormatter)
    importlib.import_module(f"sceneadapt.commands.{COMMANDS[name].module}").arguments(parser)
    with pytest.raises(SystemExit) as e:
        main([name, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "example" in out and COMMANDS[name].example.split()[1] in out
    for action in parser._actions:
        if action.help in (None, argparse.SUPPRESS) or action.default in (None, False, argparse.SUPPRESS):
            continue
        assert action.help and "default" in HelpFormatter("x")._get_help_string(action).lower(), (name, action.dest)
    assert all(a.help for a in parser._actions if a.option_strings), f"{name}: an option without help"


def test_loading_the_text_encoder_draws_no_bar(capfd):
    from sceneadapt.text import build_text_encoder

    build_text_encoder("minilm").encode(["a person walks"])
    err = capfd.readouterr().err
    assert "Loading weights" not in err and "it/s" not in err


def test_fit_bar_describes_steps_not_negative_epochs(tiny_world: Path, tmp_path: Path):
    from test_cli_stages import RECIPE

    from sceneadapt.training.cli import StepProgressBar, build_cli

    r = yaml.safe_load(yaml.safe_dump(RECIPE))
    r["data"]["init_args"]["root"] = str(tiny_world / "humanml3d")
    r["trainer"]["enable_progress_bar"] = True
    recipe = tmp_path / "r.yaml"
    recipe.write_text(yaml.safe_dump(r))
    cli = build_cli(["-c", str(recipe), f"--trainer.default_root_dir={tmp_path}"], run=False)
    bar = cli.trainer.progress_bar_callback
    assert isinstance(bar, StepProgressBar)
    bar._trainer = cli.trainer  # what Lightning sets when the run starts
    text = bar._get_train_description(0)
    assert "step 0/4" in text and "-2" not in text


@pytest.mark.parametrize("name", ["fit", "validate", "test", "predict"])
def test_lightning_commands_have_a_short_help_with_recipe_examples(name, capsys):
    assert main([name, "--help"]) == 0
    out = capsys.readouterr().out
    examples = [line for line in out.splitlines() if line.startswith(f"  sceneadapt {name} -c recipes/")]
    assert len(out.splitlines()) < 30 and 1 <= len(examples) <= 3
    root = Path(__file__).resolve().parents[1]
    assert all((root / line.split()[3]).is_file() for line in examples)  # the recipes named exist
    assert f"sceneadapt {name} --help-all" in out and "--data.help HumanML3DDataModule" in out
    assert f"sceneadapt {name} --model.help TextToMotion | Inbetweening | SceneAware" in out


def test_help_all_is_lightnings_full_text(capsys):
    try:
        rc = main(["fit", "--help-all"])
    except SystemExit as e:  # jsonargparse exits after printing its help
        rc = e.code
    out = capsys.readouterr().out
    assert rc == 0 and "--trainer.accelerator" in out and len(out.splitlines()) > 100


@pytest.mark.parametrize("argv", [["fit"], ["fit", "--trainer.max_steps=3"], ["validate"]])
def test_no_recipe_is_one_line_saying_what_to_give(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "-c recipes/demo/stage0_t2m.yaml" in err and "fit.data" not in err
