"""What ``sceneadapt fit`` prints is progress and results: no Lightning advertisement, no "GPU available:
False" chatter, no model-summary precision note and no "modules in eval mode" warning for a backbone frozen
by design, while the lines about the user's recipe stay and a module left in eval mode by mistake is still
warned about; without a progress bar, progress lines."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import yaml
from test_cli_stages import RECIPE, _sceneadapt

from sceneadapt.training.quiet import frozen_by_design, one_line_warnings

CHATTER = ("💡", "litlogger", "litmodels", "module(s) in eval mode", "GPU available: False", "TPU available: False",
           "is not supported by the model summary")


@pytest.fixture(scope="module")
def stage0(tiny_world: Path, tmp_path_factory) -> tuple[Path, str]:
    root = tmp_path_factory.mktemp("fitlog")
    r = yaml.safe_load(yaml.safe_dump(RECIPE))
    r["data"]["init_args"]["root"] = str(tiny_world / "humanml3d")
    r["trainer"].update(enable_progress_bar=True, enable_model_summary=True, precision="bf16-mixed")
    recipe = root / "stage0.yaml"
    recipe.write_text(yaml.safe_dump(r))
    with pytest.MonkeyPatch.context() as env:  # bf16-mixed on any CPU: where it is emulated, asked for anyway
        env.setenv("SCENEADAPT_ALLOW_EMULATED_BF16", "1")
        run = _sceneadapt("fit", "-c", str(recipe), f"--trainer.default_root_dir={root / 'stage0'}")
    assert run.returncode == 0, run.stderr
    return root / "stage0" / "checkpoints" / "last.ckpt", run.stdout + run.stderr


def test_a_tiny_fit_prints_no_chatter(stage0):
    _, log = stage0
    assert not [line for line in log.splitlines() if any(c in line for c in CHATTER)]
    assert "`Trainer.fit` stopped: `max_steps=4` reached." in log and "step 4/4" in log  # the bar's step count moves
    assert "limit_val_batches=1" in log  # a line about the recipe stays


def test_a_stage1_fit_on_a_frozen_backbone_is_not_warned_about_its_eval_mode(stage0, tiny_world, tmp_path):
    ckpt, _ = stage0
    r = yaml.safe_load(yaml.safe_dump(RECIPE))
    r["model"] = {"class_path": "sceneadapt.stages.Inbetweening",
                  "init_args": {"base_ckpt": str(ckpt), "sampling": {"steps": 3}}}
    r["data"]["init_args"]["root"] = str(tiny_world / "humanml3d")
    r["trainer"]["enable_model_summary"] = True
    recipe = tmp_path / "stage1.yaml"
    recipe.write_text(yaml.safe_dump(r))
    run = _sceneadapt("fit", "-c", str(recipe), f"--trainer.default_root_dir={tmp_path / 'stage1'}")
    assert run.returncode == 0, run.stderr
    log = run.stdout + run.stderr
    assert "eval" in run.stdout  # the summary still shows the backbone's mode
    assert not [line for line in log.splitlines() if any(c in line for c in CHATTER)]
    # no bar (the recipe's enable_progress_bar: false, as make demo runs): progress lines instead
    steps = [line for line in run.stderr.splitlines() if line.startswith("sceneadapt fit: step ")]
    assert steps[-1].startswith("sceneadapt fit: step 4/4 (100%) · train/loss ") and len(steps) == 4


def test_only_frozen_parts_in_eval_mode_are_by_design():
    net = torch.nn.Sequential(torch.nn.Linear(2, 2), torch.nn.Sequential(torch.nn.Linear(2, 2), torch.nn.Dropout()))
    assert frozen_by_design(net) is None  # nothing in eval mode
    net[1].requires_grad_(False)
    net[1].eval()
    assert frozen_by_design(net) == 3  # the frozen part and its two children
    net[0].eval()  # trainable weights in eval mode: a mistake worth the warning
    assert frozen_by_design(net) is None
    net[0].train()
    stray = torch.nn.Sequential(net, torch.nn.Dropout().eval())  # a parameter-free module in eval outside it
    assert frozen_by_design(stray) is None


def test_a_warning_that_stays_is_one_line_naming_the_command(monkeypatch):
    import warnings

    monkeypatch.setattr(warnings, "formatwarning", warnings.formatwarning)  # restored after the test
    one_line_warnings("fit")
    text = warnings.formatwarning("data/world/trumans: the val split\n has no clips", UserWarning, "/x/trumans.py", 429,
                                  "return self._loader()")
    assert text == "sceneadapt fit: warning: data/world/trumans: the val split has no clips\n"
