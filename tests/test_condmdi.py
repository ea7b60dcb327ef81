"""CondMDI, the Table 3 baseline: the Stage 0 model exactly at initialisation, its checkpoint rebuilt by
``load_stage`` without the base file, keyframes read after a short training on a task only they can solve,
``sceneadapt fit`` from the recipe form, its Table 3 row and claim in ``sceneadapt evaluate``, and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import lightning as L
import pytest
import torch
import yaml
from tiny_stage_files import write_stage0

from sceneadapt.commands import main
from sceneadapt.diffusion.samplers import SamplingOptions
from sceneadapt.errors import InputError
from sceneadapt.stages import CondMDI, Conditions, TextToMotion, load_stage
from sceneadapt.stages.checkpoint import write_checkpoint
from sceneadapt.stages.condmdi import random_keyframe_mask

RUN = dict(steps=3, seed=1, anchor_start=False, progress=False)


def _keys(B: int = 3, T: int = 40, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    key_mask = torch.zeros(B, T, dtype=torch.bool)
    key_mask[:, ::10] = True
    return torch.randn(B, T, 263, generator=g), key_mask, torch.tensor([T, T - 10, T - 20][:B])


def test_at_initialisation_it_samples_as_its_stage0_base(tmp_path: Path):
    s0_path = write_stage0(tmp_path / "s0.ckpt")
    s0, cm = load_stage(s0_path, TextToMotion), CondMDI(base_ckpt=str(s0_path)).eval()
    keyframes, key_mask, lengths = _keys()
    # no text: the null text in one term, as Stage 0 samples at w_t = 1; the keyframes add exactly nothing yet
    got = cm.sample(Conditions(keyframes=keyframes, key_mask=key_mask), lengths, SamplingOptions(**RUN))
    want = s0.sample(Conditions(), lengths, SamplingOptions(w_t=1.0, **RUN))
    assert torch.equal(got, want)
    text = torch.randn(3, s0.text_dim, generator=torch.Generator().manual_seed(1))
    got = cm.sample(Conditions(text_emb=text, keyframes=keyframes, key_mask=key_mask), lengths, SamplingOptions(w_t=2.5, **RUN))
    assert torch.equal(got, s0.sample(Conditions(text_emb=text), lengths, SamplingOptions(w_t=2.5, **RUN)))
    # once its keyframe weights are not zero, the keyframes change the samples
    with torch.no_grad():
        cm.keyframe_input.proj.weight.normal_(0.0, 0.1, generator=torch.Generator().manual_seed(2))
    moved = cm.sample(Conditions(keyframes=keyframes, key_mask=key_mask), lengths, SamplingOptions(**RUN))
    assert not torch.allclose(moved, want, atol=1e-3)


def test_checkpoint_rebuilds_without_the_base_file(tmp_path: Path):
    s0_path = write_stage0(tmp_path / "s0.ckpt")
    cm = CondMDI(base_ckpt=str(s0_path), num_keyframes=7, sampling={"steps": 3}).eval()
    with torch.no_grad():
        cm.keyframe_input.proj.weight.normal_(0.0, 0.1, generator=torch.Generator().manual_seed(3))
        cm.backbone.output_process.bias.add_(0.5)  # a backbone of its own, not the base's
    path = write_checkpoint(cm, tmp_path / "condmdi.ckpt")
    s0_path.unlink()
    back = load_stage(path)
    assert type(back) is CondMDI and back.num_keyframes == 7
    assert back.state_dict().keys() == cm.state_dict().keys()
    assert all(torch.equal(a, b) for a, b in zip(back.state_dict().values(), cm.state_dict().values()))
    keyframes, key_mask, lengths = _keys()
    cond = Conditions(keyframes=keyframes, key_mask=key_mask)
    assert torch.equal(back.sample(cond, lengths, SamplingOptions(**RUN)), cm.sample(cond, lengths, SamplingOptions(**RUN)))
    # `sceneadapt predict`: a batch without a key mask is keyed at training keyframes, the same every run
    batch = {"motion": keyframes, "lengths": lengths}
    first, again = back.predict_step(batch, 0), back.predict_step(batch, 0)
    assert torch.equal(first["key_mask"], again["key_mask"])
    assert first["joints"].shape == (3, 40, 22, 3) and first["key_mask"].sum(1).tolist() == [7, 7, 7]
    with pytest.raises(InputError, match="expected CondMDI"):
        load_stage(write_stage0(tmp_path / "other.ckpt"), CondMDI)


def test_random_keyframes_lie_within_each_clip():
    lengths = torch.tensor([30, 12, 5])
    mask = random_keyframe_mask(lengths, 32, 8, torch.Generator().manual_seed(0))
    assert mask.sum(1).tolist() == [8, 8, 5]  # a clip shorter than the count is keyed at every frame
    assert not mask[0, 30:].any() and not mask[1, 12:].any() and not mask[2, 5:].any()


class _LevelClips(torch.utils.data.Dataset):
    """Clips that hold one random level ``a · u`` (fixed direction ``u``) over all their frames: only a keyframe
    tells a clip's level, so a model that reproduces it reads its keyframes."""

    def __init__(self, text_dim: int, n: int = 4096, T: int = 24):
        self.u = torch.randn(263, generator=torch.Generator().manual_seed(5)) / 4
        self.text_dim, self.n, self.T = text_dim, n, T

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> dict:
        a = torch.randn((), generator=torch.Generator().manual_seed(i))
        return {"motion": (a * self.u).expand(self.T, 263).clone(), "pad_mask": torch.zeros(self.T, dtype=torch.bool),
                "lengths": torch.tensor(self.T), "text_emb": torch.zeros(self.text_dim)}


def test_keyframes_are_honoured_after_a_short_training(tmp_path: Path):
    torch.manual_seed(0)
    cm = CondMDI(base_ckpt=str(write_stage0(tmp_path / "s0.ckpt")), num_keyframes=2, keyframe_mask_prob=0.0,
                 optim={"lr": 5e-3}, losses={"lambda_joints": 0.0, "lambda_vel": 0.0})
    data = _LevelClips(cm.text_dim)
    levels = torch.tensor([-1.5, -0.5, 0.7, 1.8])
    target = levels[:, None, None] * data.u.expand(4, data.T, 263)
    key_mask = torch.zeros(4, data.T, dtype=torch.bool)
    key_mask[:, data.T // 2] = True  # one keyframe in the middle: the whole clip should follow it

    def level_error() -> float:
        x = cm.sample(Conditions(keyframes=target, key_mask=key_mask), torch.full((4,), data.T), SamplingOptions(**RUN))
        return float((x - target)[~key_mask].pow(2).mean().sqrt())

    before = level_error()
    trainer = L.Trainer(max_steps=60, logger=False, enable_progress_bar=False, enable_model_summary=False,
                        enable_checkpointing=False, accelerator="cpu", devices=1, default_root_dir=tmp_path)
    trainer.fit(cm, torch.utils.data.DataLoader(data, batch_size=8, shuffle=False))
    after = level_error()
    assert after < 0.3 * before, (before, after)


def _fit_recipe(tmp_path: Path, world: Path, base: Path) -> Path:
    recipe = yaml.safe_load((Path(__file__).resolve().parents[1] / "recipes/demo/stage1_condmdi.yaml").read_text())
    recipe["model"]["init_args"].update(base_ckpt=str(base), num_keyframes=5, sampling={"steps": 3})
    recipe["data"]["init_args"].update(root=str(world / "humanml3d"), batch_size=2, text_encoder="hash:16",
                                       max_motion_length=64)
    recipe["data"]["init_args"].pop("bucket_pool")
    recipe["trainer"].update(max_steps=2, val_check_interval=2, limit_val_batches=1, log_every_n_steps=1,
                             enable_progress_bar=False, default_root_dir=str(tmp_path / "run"), accelerator="cpu", devices=1)
    path = tmp_path / "condmdi.yaml"
    path.write_text(yaml.safe_dump(recipe))
    return path


@pytest.mark.slow
def test_fit_from_the_recipe_form_and_bad_base(tiny_world: Path, tmp_path: Path, capsys):
    base = write_stage0(tmp_path / "s0.ckpt")
    recipe = _fit_recipe(tmp_path, tiny_world, base)
    assert main(["fit", "-c", str(recipe)]) == 0
    last = tmp_path / "run" / "checkpoints" / "last.ckpt"
    base.unlink()  # the checkpoint holds the whole network: the base is a record, not read again
    model = load_stage(last)
    assert type(model) is CondMDI and model.num_keyframes == 5 and model.text_encoder_name == "hash:16"
    assert bool((model.std != 1).any())  # the data's statistics, which the untrained base did not carry
    # generate takes the CondMDI checkpoint with keyframes and no text (the null text, as its Table 3 row samples)
    joints = sorted((tiny_world / "humanml3d" / "new_joints").glob("*.npy"))[0]
    out = tmp_path / "generated"
    assert main(["generate", "--ckpt", str(last), "--text", "", "--keyframes", str(joints), "--key-stride", "10",
                 "--seconds", "1", "--sampler", "ddim", "--steps", "3", "--video", "none", "--out", str(out)]) == 0
    assert json.loads((out / "samples.json").read_text())["args"]["keyframes"] == str(joints)
    capsys.readouterr()
    # a CondMDI checkpoint is no Stage 0 base: one line naming the file, exit 2
    assert main(["fit", "-c", str(recipe), f"--model.init_args.base_ckpt={last}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(last) in err[0] and "not a Stage 0 checkpoint" in err[0], err


@pytest.mark.slow
def test_evaluate_reports_the_condmdi_row_and_claim(tiny_world: Path, tmp_path: Path, capsys):
    from evaluate_fixtures import build_models, write_recipe

    from sceneadapt.eval.recipe import load_recipe
    from sceneadapt.eval.runner import Evaluation

    files = build_models(tiny_world, tmp_path / "models")
    torch.manual_seed(4)
    condmdi = write_checkpoint(CondMDI(base_ckpt=str(files["stage0"])), tmp_path / "models" / "condmdi.ckpt")
    out, evalset = tmp_path / "report", tmp_path / "evalset.json"

    def recipe(name: str, entry) -> Path:
        return write_recipe(tmp_path / name, tiny_world, files, out, evalset, scene={},
                            inbetween={"keyframe_stride": 20, "cakey": str(files["cakey"]), "condmdi": entry})

    assert main(["evaluate", "-c", str(recipe("eval.yaml", str(condmdi))), "--quiet"]) == 0
    res = json.loads((out / "results.json").read_text())
    rows = {r["role"]: r for r in res["tables"]["inbetween"]}
    assert [r["role"] for r in res["tables"]["inbetween"]] == ["gt", "imputation", "condmdi", "cakey"]
    assert rows["condmdi"]["generate_s"] > 0 and rows["condmdi"]["metrics"]["seconds_per_sample"]["mean"] > 0
    # at initialisation both are Stage 0 with the null text, nothing imputed: the same samples
    for key in ("mjpe_all", "mjpe_key", "fid"):
        assert rows["condmdi"]["metrics"][key]["mean"] == pytest.approx(rows["cakey"]["metrics"][key]["mean"], abs=1e-4)
    (claim,) = [c for c in res["claims"] if c["claim"].startswith("CaKey beats CondMDI")]
    assert claim["status"] in ("not reproduced", "within noise") and "s/sample" in claim["evidence"]
    assert "CondMDI" in (out / "report.md").read_text()

    absent = str(tmp_path / "none.ckpt")
    ev = Evaluation(load_recipe(recipe("optional.yaml", {"path": absent, "optional": True}))).load(embedder=False)
    assert [r.role for r in ev.inbetween_rows] == ["imputation", "cakey"]
    assert f"CondMDI: not evaluated ({absent} is absent)." in ev.notes
    capsys.readouterr()
    for entry, fault in ((absent, "not found"), (str(files["stage0"]), "expected CondMDI")):
        assert main(["evaluate", "-c", str(recipe("bad.yaml", entry)), "--quiet", "--out", str(tmp_path / "bad")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and fault in err[0], err
