"""The Python API and bulk generation: the README's pipeline example as written, ``generate --prompts``
with repetitions and its ``results.npz`` bundle, and the two giving the same motion for a seed."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from tiny_stage_files import write_room, write_stage0, write_stage2

from sceneadapt import Motion, SceneAdaptPipeline
from sceneadapt.commands import main
from sceneadapt.errors import InputError
from sceneadapt.export.bundle import read_bundle

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("pipe")
    s0 = write_stage0(root / "stage0.ckpt")
    write_stage2(s0, root / "stage2.safetensors")
    write_room(root / "room.glb")
    return root


def readme_block(heading: str) -> str:
    text = README.read_text()
    section = text[text.index(heading):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_readme_pipeline_example_runs_as_written(files, monkeypatch, capsys):
    monkeypatch.chdir(files)
    scope: dict = {}
    exec(compile(readme_block("### Python API"), "README.md", "exec"), scope)
    motion = scope["motion"]
    assert isinstance(motion, Motion) and motion.joints.shape == (120, 22, 3) and motion.features.shape == (120, 263)
    assert "(120, 22, 3) (120, 263)" in capsys.readouterr().out
    assert (files / "walk.glb").stat().st_size > 1000
    # placed in the room: the canonical motion moved to the start pose (x, z, heading)
    import torch

    from sceneadapt.motion import joints_from_features
    from sceneadapt.scene import to_world

    canonical = joints_from_features(torch.from_numpy(motion.features), abs_root=motion.abs_root)
    placed = to_world(canonical.double(), torch.tensor([0.5, -1.0], dtype=torch.float64), torch.tensor(1.57, dtype=torch.float64))
    np.testing.assert_allclose(motion.joints, placed.numpy(), atol=1e-4)


def test_pipeline_is_seeded_and_matches_generate(files, tmp_path):
    pipe = SceneAdaptPipeline.from_checkpoints(files / "stage0.ckpt")
    a = pipe("a person jumps", seconds=1.5, seed=3, steps=4)
    b = pipe("a person jumps", seconds=1.5, seed=3, steps=4)
    c = pipe("a person jumps", seconds=1.5, seed=4, steps=4)
    np.testing.assert_array_equal(a.joints, b.joints)
    assert np.abs(a.joints - c.joints).max() > 1e-3
    assert main(["generate", "--ckpt", str(files / "stage0.ckpt"), "--text", "a person jumps", "--seconds", "1.5",
                 "--steps", "4", "--seed", "3", "--video", "none", "--out", str(tmp_path)]) == 0
    np.testing.assert_allclose(np.load(tmp_path / "sample00_joints.npy"), a.joints, atol=1e-6)
    a.to_bvh(tmp_path / "a.bvh")
    assert (tmp_path / "a.bvh").read_text().startswith("HIERARCHY")
    with pytest.raises(InputError, match="Stage 2"):
        pipe("a person walks", scene=files / "room.glb")


def test_generate_prompts_writes_every_repetition_and_the_bundle(files, tmp_path):
    prompts = tmp_path / "prompts.txt"
    prompts.write_text("a person walks forward\n\na person waves#1.5\na person sits down # 1\n")
    out = tmp_path / "out"
    rc = main(["generate", "--ckpt", str(files / "stage0.ckpt"), "--prompts", str(prompts), "--repetitions", "2",
               "--seconds", "2", "--steps", "2", "--sampler", "ddim", "--video", "none", "--out", str(out)])
    assert rc == 0
    assert sorted(p.name for p in out.glob("*_joints.npy")) == [f"sample{i:02d}_joints.npy" for i in range(6)]
    b = read_bundle(out / "results.npz")
    assert b["joints"].shape == (6, 40, 22, 3) and b["features"].shape == (6, 40, 263)
    assert b["lengths"].tolist() == [40, 40, 30, 30, 20, 20]
    assert b["texts"].tolist() == ["a person walks forward"] * 2 + ["a person waves"] * 2 + ["a person sits down"] * 2
    assert b["seeds"].tolist() == [0, 1, 2, 3, 4, 5]  # sample i: seed + i
    for i, n in enumerate(b["lengths"]):
        np.testing.assert_array_equal(b["joints"][i, :n], np.load(out / f"sample{i:02d}_joints.npy"))
        assert not b["joints"][i, n:].any()


@pytest.mark.parametrize("line, fault", [("a person walks#soon", "'#soon' is not a length"),
                                         ("#3", "empty caption"), ("a person runs#-2", "positive number")])
def test_bad_prompt_line_is_one_error_naming_the_line(files, tmp_path, capsys, line, fault):
    prompts = tmp_path / "p.txt"
    prompts.write_text(f"a person walks\n{line}\n")
    rc = main(["generate", "--ckpt", str(files / "stage0.ckpt"), "--prompts", str(prompts), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "p.txt:2: " in err and fault in err and len(err.splitlines()) == 1
    assert not (tmp_path / "o").exists()


def generate_runs(base: list[str], runs: dict[str, list[str]], out: Path) -> tuple[dict, dict]:
    """``generate`` once per named set of extra flags: the first sample's joints and the run's recorded args."""
    import json

    joints, args = {}, {}
    for name, extra in runs.items():
        assert main(base + extra + ["--out", str(out / name)]) == 0
        joints[name] = np.load(out / name / "sample00_joints.npy")
        args[name] = json.loads((out / name / "samples.json").read_text())["args"]
    return joints, args


def test_generate_and_the_pipeline_guide_as_the_models_recipe_unless_told(tmp_path, capsys):
    """A Stage 0 recipe's ``sampling.guidance_interval`` (the demo's: no guidance at the pure-noise step) is what
    ``generate`` and the pipeline sample with by default; ``--guide-every-step`` / ``guidance_interval=None``
    guide every step, and the run's record names what was used."""

    import torch
    from tiny_stage_files import TINY

    from sceneadapt.diffusion import SamplingConfig
    from sceneadapt.stages import TextToMotion
    from sceneadapt.stages.checkpoint import write_checkpoint

    torch.manual_seed(0)
    ckpt = write_checkpoint(TextToMotion(**TINY, sampling=SamplingConfig(w_t=4.0, guidance_interval=(0.0, 100.0))),
                            tmp_path / "stage0.ckpt")
    base = ["generate", "--ckpt", str(ckpt), "--text", "a person jumps", "--seconds", "1", "--steps", "4",
            "--video", "none"]
    runs = {"recipe": [], "told": ["--guidance-interval", "0", "100", "--wt", "4"], "every": ["--guide-every-step"]}
    joints, args = generate_runs(base, runs, tmp_path)
    np.testing.assert_array_equal(joints["recipe"], joints["told"])
    assert np.abs(joints["recipe"] - joints["every"]).max() > 1e-3
    assert (args["recipe"]["wt"], args["recipe"]["guidance_interval"]) == (4.0, [0.0, 100.0])
    assert (args["every"]["wt"], args["every"]["guidance_interval"]) == (4.0, None)
    pipe = SceneAdaptPipeline.from_checkpoints(ckpt)
    np.testing.assert_allclose(pipe("a person jumps", seconds=1, steps=4).joints, joints["recipe"], atol=1e-6)
    np.testing.assert_allclose(pipe("a person jumps", seconds=1, steps=4, guidance_interval=None).joints, joints["every"],
                               atol=1e-6)
    capsys.readouterr()
    assert main(base + ["--guide-every-step", "--guidance-interval", "0", "1", "--out", str(tmp_path / "both")]) == 2
    err = capsys.readouterr().err.strip()
    assert "--guide-every-step" in err and len(err.splitlines()) == 1 and not (tmp_path / "both").exists()


def test_a_stage2_adapter_file_carries_its_recipes_sampling(tmp_path, capsys):
    """``generate`` with a Stage 2 adapter file (no Lightning checkpoint) samples at the stage's recipe's
    ``sampling`` (the file records it): the same motion as those values given by hand, another motion than
    guidance at every step; a corrupt record is one error line naming the file."""
    import json

    import torch
    from tiny_stage_files import TINY_VIT

    from sceneadapt.adapters import read_adapter_config
    from sceneadapt.diffusion import SamplingConfig
    from sceneadapt.stages import SceneAware

    s0 = write_stage0(tmp_path / "stage0.ckpt")
    torch.manual_seed(1)
    recipe = SamplingConfig(w_t=3.0, w_s=1.5, guidance_interval=(0.0, 100.0))
    adapters = SceneAware(base_ckpt=str(s0), **TINY_VIT, sampling=recipe).save_adapter_file(tmp_path / "s2.safetensors")
    assert SceneAware.from_adapter_file(s0, adapters).sampling == recipe
    room = write_room(tmp_path / "room.glb")
    base = ["generate", "--ckpt", str(s0), "--adapters", str(adapters), "--text", "a person walks", "--scene",
            str(room), "--start=0.5,-1.0,1.57", "--seconds", "1", "--steps", "4", "--video", "none"]
    runs = {"file": [], "told": ["--wt", "3", "--ws", "1.5", "--guidance-interval", "0", "100"],
            "every": ["--guide-every-step"]}
    joints, args = generate_runs(base, runs, tmp_path)
    np.testing.assert_array_equal(joints["file"], joints["told"])
    assert np.abs(joints["file"] - joints["every"]).max() > 1e-4
    assert (args["file"]["wt"], args["file"]["ws"], args["file"]["guidance_interval"]) == (3.0, 1.5, [0.0, 100.0])

    config = read_adapter_config(adapters)
    config["sampling"]["w_s"] = -1.0
    bad = tmp_path / "bad.safetensors"
    from safetensors.torch import load_file, save_file

    from sceneadapt.adapters.io import META_KEY

    save_file(load_file(str(adapters)), str(bad), metadata={META_KEY: json.dumps(config)})
    capsys.readouterr()
    assert main(base[:3] + ["--adapters", str(bad)] + base[5:] + ["--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err.strip()
    assert str(bad) in err and "w_s" in err and len(err.splitlines()) == 1 and not (tmp_path / "bad").exists()
