"""The precision a model was trained in and a sample set sampled in, recorded beside them, and read back.

Tiny stages fit a couple of steps through Lightning in ``bf16-mixed`` and in ``32-true`` (on any CPU:
where bf16 is emulated it is only slower); their checkpoints and adapter files record it. The CPU's bf16
capability is then faked both ways (the probe :func:`sceneadapt.precision.cpu_bf16_flags`), so a
bf16-trained model samples on an fp32-only machine and an fp32-trained one in bf16 on a bf16-native one,
whatever the CPU under the test. bf16 asked for where it is emulated is one line naming the option.
Files written before the record load and read "not recorded"."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import lightning as L
import numpy as np
import pytest
import torch
from tiny_stage_files import TINY

from sceneadapt import precision as P
from sceneadapt.adapters.io import adapter_precision, read_adapter_config
from sceneadapt.commands import main
from sceneadapt.errors import InputError
from sceneadapt.pipeline import SceneAdaptPipeline
from sceneadapt.stages import Inbetweening, TextToMotion, load_stage
from sceneadapt.stages.checkpoint import checkpoint_precision

LEGACY = Path(__file__).parent / "fixtures" / "legacy_adapters"


def _fit(module, world: Path, root: Path, precision: str) -> L.Trainer:
    from sceneadapt.datamodules.humanml3d import HumanML3DDataModule

    dm = HumanML3DDataModule(str(world / "humanml3d"), batch_size=4, abs_root=True, text_encoder="hash:16",
                             max_motion_length=64)
    trainer = L.Trainer(accelerator="cpu", devices=1, precision=precision, max_steps=2, default_root_dir=root,
                        logger=False, enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0,
                        num_sanity_val_steps=0, enable_checkpointing=False)
    trainer.fit(module, dm)
    return trainer


@pytest.fixture(scope="module")
def trained(tiny_world: Path, tmp_path_factory) -> dict[str, Path]:
    """Stage 0 fitted in bf16-mixed and in 32-true, and CaKey adapters fitted in bf16-mixed on the first."""
    root = tmp_path_factory.mktemp("precision_record")
    files = {}
    for name, precision in (("bf16", "bf16-mixed"), ("fp32", "32-true")):
        torch.manual_seed(0)
        files[name] = root / f"stage0_{name}.ckpt"
        _fit(TextToMotion(**TINY), tiny_world, root, precision).save_checkpoint(files[name])
    torch.manual_seed(1)
    stage1 = Inbetweening(base_ckpt=str(files["bf16"]))
    _fit(stage1, tiny_world, root, "bf16-mixed")
    files["adapters"] = stage1.save_adapter_file(root / "cakey.safetensors")
    return files


@pytest.fixture
def cpu_flags(monkeypatch):
    """Fake the native-bf16 flags the CPU probe reports (``set()``: an fp32-only CPU)."""
    monkeypatch.setattr(P, "_warned", set())
    monkeypatch.delenv(P.ALLOW_EMULATED, raising=False)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)

    def fake(flags: set[str]) -> None:
        monkeypatch.setattr(P, "cpu_bf16_flags", lambda cpuinfo="/proc/cpuinfo": set(flags))

    return fake


def test_a_fit_records_its_precision_in_the_checkpoint_and_the_adapter_file(trained):
    for name, lightning in (("bf16", "bf16-mixed"), ("fp32", "32-true")):
        record = checkpoint_precision(trained[name])
        assert record is not None and record["lightning"] == lightning
        assert record["device"] == "cpu" and record["machine"] == P.cpu_model_name()
        assert record["bf16_native"] is P.bf16_support("cpu").native
        assert P.describe_training(record).startswith(f"{lightning} on {P.cpu_model_name()} (bf16 ")
    config = read_adapter_config(trained["adapters"])
    assert adapter_precision(config)["lightning"] == "bf16-mixed"
    side = json.loads(trained["adapters"].with_name("cakey.adapter_config.json").read_text())
    assert side["training"]["precision"] == config["training"]["precision"]  # the JSON people read says it too


def test_files_written_without_a_fit_or_before_the_record_load_and_read_not_recorded(tmp_path):
    from sceneadapt.stages.checkpoint import write_checkpoint

    fresh = write_checkpoint(TextToMotion(**TINY), tmp_path / "fresh.ckpt")  # no Trainer: nothing trained
    assert checkpoint_precision(fresh) is None and P.describe_training(checkpoint_precision(fresh)) == "not recorded"
    assert checkpoint_precision(LEGACY / "stage0.ckpt") is None
    load_stage(LEGACY / "stage0.ckpt", TextToMotion)  # still loads
    legacy = read_adapter_config(LEGACY / "cakey.safetensors")
    assert adapter_precision(legacy) is None and P.describe_training(adapter_precision(legacy)) == "not recorded"
    stage1 = Inbetweening.from_adapter_file(str(LEGACY / "stage0.ckpt"), LEGACY / "cakey.safetensors")
    assert isinstance(stage1, Inbetweening)


def test_bf16_trained_samples_on_an_fp32_only_machine(trained, cpu_flags):
    cpu_flags(set())
    assert P.resolve_precision("auto", "cpu") is None
    pipe = SceneAdaptPipeline.from_checkpoints(trained["bf16"])
    motion = pipe("a person walks", seconds=1, seed=0, steps=3, precision="auto")
    assert np.isfinite(motion.joints).all()
    with pytest.raises(InputError, match=r"^precision: bf16 is emulated on this CPU \(.+\): use precision: auto or fp32"):
        pipe("a person walks", seconds=1, seed=0, steps=3, precision="bf16")


def test_fp32_trained_samples_in_bf16_on_a_bf16_native_machine(trained, cpu_flags):
    cpu_flags({"avx512_bf16"})
    assert P.resolve_precision("auto", "cpu") is torch.bfloat16
    pipe = SceneAdaptPipeline.from_checkpoints(trained["fp32"])
    bf16 = pipe("a person walks", seconds=1, seed=0, steps=3, precision="auto")
    fp32 = pipe("a person walks", seconds=1, seed=0, steps=3, precision="fp32")
    assert np.isfinite(bf16.joints).all()
    assert np.abs(bf16.joints - fp32.joints).max() > 0  # bf16 arithmetic really ran (autocast was on)
    stage1 = SceneAdaptPipeline.from_checkpoints(trained["bf16"], adapters=trained["adapters"])
    keys = np.asarray(fp32.joints[[0, -1]])
    between = stage1("", seconds=1, seed=0, steps=3, keyframes=keys, key_frames=[0, -1], precision="auto")
    assert np.isfinite(between.joints).all()


def test_generate_records_the_resolved_precision_and_refuses_emulated_bf16(trained, cpu_flags, tmp_path, capsys):
    cpu_flags({"amx_bf16"})
    base = ["generate", "--ckpt", str(trained["fp32"]), "--text", "a person jumps", "--seconds", "1", "--steps", "3",
            "--video", "none"]
    assert main(base + ["--out", str(tmp_path / "auto")]) == 0
    record = json.loads((tmp_path / "auto" / "samples.json").read_text())["args"]["sampled_in"]
    assert (record["precision"], record["requested"], record["bf16_native"]) == ("bf16", "auto", True)
    assert P.describe_sampling(record) == f"sampled in bf16 (auto) on {P.cpu_model_name()} (bf16 native)"
    cpu_flags(set())
    capsys.readouterr()
    assert main(base + ["--precision", "bf16", "--out", str(tmp_path / "refused")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--precision: bf16 is emulated on this CPU (" in err[0], err
    assert "use --precision auto or fp32" in err[0] and P.ALLOW_EMULATED in err[0]
    assert not (tmp_path / "refused").exists()
    assert main(base + ["--precision", "fp16", "--out", str(tmp_path / "fp16")]) == 2  # argparse: not a choice
    assert not (tmp_path / "fp16").exists()


def test_an_evaluation_asking_bf16_where_emulated_stops_as_its_models_load(trained, cpu_flags, tmp_path):
    from sceneadapt.eval.recipe import load_recipe
    from sceneadapt.eval.runner import Evaluation

    cpu_flags(set())
    path = tmp_path / "eval.yaml"
    path.write_text(json.dumps({"evaluator": str(tmp_path / "e.ckpt"), "stage0": str(trained["bf16"]),
                                "out": str(tmp_path / "out"), "evalset": {"path": str(tmp_path / "es.json")},
                                "data": {"world": str(tmp_path)}, "inbetween": {"imputation": False},
                                "scene_inbetween": {"enabled": False}}))
    Evaluation(load_recipe(path)).load(embedder=False)  # auto: fp32 here, the bf16-trained model loads and is kept
    with pytest.raises(InputError, match=r"^sampling.precision: bf16 is emulated on this CPU .*: use "
                                         r"sampling.precision: auto or fp32"):
        Evaluation(load_recipe(path, {"sampling.precision": "bf16"})).load(embedder=False)
    assert not (tmp_path / "out").exists()


def test_fp16_or_any_other_name_is_refused_naming_the_option():
    with pytest.raises(InputError, match=r"^sampling.precision: must be one of auto \| fp32 \| bf16, got 'fp16'"):
        P.resolve_precision("fp16", "cpu", "sampling.precision")


def test_a_bf16_trainer_precision_where_emulated_is_refused_by_the_cli(cpu_flags, monkeypatch):
    cpu_flags(set())
    with pytest.raises(InputError, match=r"^--trainer.precision: bf16 is emulated on this CPU .*: use "
                                         r"--trainer.precision 32-true, or leave it out"):
        P.check_trainer_precision("bf16-mixed", "cpu")
    P.check_trainer_precision("32-true", "cpu")  # fp32 always passes
    cpu_flags({"avx512_bf16"})
    P.check_trainer_precision("bf16-mixed", "cpu")
    cpu_flags(set())
    monkeypatch.setenv(P.ALLOW_EMULATED, "1")
    monkeypatch.setattr(P, "measured_bf16_slowdown", lambda n=128, reps=3: 312.0)
    P.check_trainer_precision("bf16-true", "cpu")  # the escape: honoured


def test_the_cli_refuses_before_it_trains(cpu_flags, tiny_world, tmp_path):
    from sceneadapt.training.cli import run_lightning_cli

    cpu_flags(set())
    recipe = tmp_path / "r.yaml"
    recipe.write_text(json.dumps({
        "model": {"class_path": "sceneadapt.stages.TextToMotion", "init_args": {
            "text_encoder": "hash:16", "backbone": {"latent_dim": 32, "num_layers": 2, "num_heads": 2, "ff_size": 64}}},
        "data": {"class_path": "sceneadapt.datamodules.HumanML3DDataModule",
                 "init_args": {"root": str(tiny_world / "humanml3d"), "batch_size": 4, "text_encoder": "hash:16"}},
        "trainer": {"max_steps": 1, "accelerator": "cpu", "precision": "bf16-mixed", "enable_progress_bar": False}}))
    with pytest.raises(InputError, match=r"^--trainer.precision: bf16 is emulated on this CPU"):
        run_lightning_cli(["fit", "-c", str(recipe), f"--trainer.default_root_dir={tmp_path / 'run'}"])
    assert not (tmp_path / "run").exists()


def test_results_and_report_name_the_sampling_and_each_models_training_precision(trained, cpu_flags):
    from sceneadapt.eval.evaluate import precision_of
    from sceneadapt.eval.report import precision_line

    cpu_flags({"amx_bf16"})
    fresh = str(LEGACY / "cakey.safetensors")
    ev = SimpleNamespace(recipe=SimpleNamespace(sampling=SimpleNamespace(mode="auto")),
                         common={"autocast_dtype": torch.bfloat16})
    tables = {"scene_t2m": [{"source": None}, {"source": str(trained["bf16"])}],
              "inbetween": [{"source": str(trained["adapters"])}, {"source": fresh}], "probes": {"obstacle": {}}}
    record = precision_of(ev, tables, "cpu")
    assert record["sampled"]["precision"] == "bf16" and record["sampled"]["requested"] == "auto"
    assert record["trained"][str(trained["adapters"])]["lightning"] == "bf16-mixed"
    assert record["trained"][fresh] is None
    line = precision_line({"precision": json.loads(json.dumps(record))})  # as results.json holds it
    assert line.startswith(f"Precision: sampled in bf16 (auto) on {P.cpu_model_name()} (bf16 native). Trained in: ")
    assert f"bf16-mixed on {P.cpu_model_name()}" in line and f"({trained['bf16']}, {trained['adapters']})" in line
    assert f"not recorded ({fresh})" in line
    assert precision_line({}) == "Precision: not recorded."  # a results.json written before the record
    world_check = precision_of(SimpleNamespace(recipe=ev.recipe), {"scene_t2m": [{"source": None}]}, "cpu")
    assert precision_line({"precision": world_check}) == "Precision: no model rows sampled."
