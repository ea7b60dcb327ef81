"""--precision auto|fp32|bf16: auto never picks bf16 without a native bf16 unit (faked both
ways), bf16 where emulated is refused naming the option (with the escape: one warning line with the
measured ratio), cpuinfo parsing, the Lightning mapping, and the evaluation recipe's precision/sampler
keys (old ``bf16`` still read)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from sceneadapt import precision as P
from sceneadapt.diffusion.sampler_quality import default_sampling
from sceneadapt.errors import InputError
from sceneadapt.eval.recipe import load_recipe


@pytest.fixture
def cpu_flags(monkeypatch):
    """Set the native-bf16 flags the CPU probe reports; forget earlier warnings and the escape."""
    monkeypatch.setattr(P, "_warned", set())
    monkeypatch.delenv(P.ALLOW_EMULATED, raising=False)

    def fake(flags: set[str]) -> None:
        monkeypatch.setattr(P, "cpu_bf16_flags", lambda cpuinfo="/proc/cpuinfo": set(flags))

    return fake


def test_auto_takes_bf16_only_with_a_native_unit(cpu_flags, capsys):
    cpu_flags(set())  # an AVX2-only CPU (this one)
    assert P.resolve_precision("auto", "cpu") is None
    assert not P.bf16_support("cpu").native and "emulated" in P.bf16_support("cpu").reason
    assert P.lightning_precision("auto", "cpu") == "32-true"
    for flags in ({"amx_bf16"}, {"avx512_bf16"}, {"bf16"}):
        cpu_flags(flags)
        assert P.resolve_precision("auto", "cpu") is torch.bfloat16
        assert P.lightning_precision("auto", "cpu") == "bf16-mixed"
    assert P.resolve_precision("fp32", "cpu") is None  # even where bf16 is native
    assert capsys.readouterr().err == ""  # nothing forced: no warning


def test_bf16_where_emulated_is_refused_naming_the_option_unless_the_escape_is_set(cpu_flags, capsys, monkeypatch):
    cpu_flags(set())
    for where in ("--precision", "sampling.precision"):
        with pytest.raises(InputError, match=rf"^{where}: bf16 is emulated on this CPU \(.+\): use {where}:? auto or fp32"):
            P.resolve_precision("bf16", "cpu", where)
    monkeypatch.setenv(P.ALLOW_EMULATED, "1")
    monkeypatch.setattr(P, "measured_bf16_slowdown", lambda n=128, reps=3: 312.0)
    assert P.resolve_precision("bf16", "cpu") is torch.bfloat16  # honoured
    assert P.resolve_precision("bf16", "cpu") is torch.bfloat16
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"sceneadapt: warning: bf16 forced ({P.ALLOW_EMULATED}=1) but this CPU")
    assert "312x slower than fp32" in err[0]
    cpu_flags({"amx_bf16"})
    monkeypatch.delenv(P.ALLOW_EMULATED)
    assert P.resolve_precision("bf16", "cpu") is torch.bfloat16  # native: neither refused nor warned about
    assert capsys.readouterr().err == ""


def test_measured_slowdown_is_a_positive_ratio():
    assert P.measured_bf16_slowdown(n=32, reps=1) > 0


def test_machine_line_names_the_cpu_threads_and_a_measured_gemm_rate(monkeypatch):
    monkeypatch.setattr(P, "cpu_model_name", lambda: "Test CPU")
    rate = P.fp32_gemm_gflops(n=256, reps=2)
    assert 0 < rate < float("inf")  # a positive, finite rate (its size depends on the load: not asserted)
    line = P.machine_line()
    assert line.startswith(f"Test CPU, {torch.get_num_threads()} threads, fp32 GEMM ") and line.endswith(" GFLOP/s")
    assert float(line.split("GEMM ")[1].split()[0]) > 0


def test_cpuinfo_flags_x86_and_arm(tmp_path, monkeypatch):
    monkeypatch.setattr(torch.cpu, "get_capabilities", lambda: {})  # the file alone decides
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx2 avx512f avx512_bf16 amx_tile\n")
    assert P.cpu_bf16_flags(info) == {"avx512_bf16"}
    info.write_text("processor\t: 0\nFeatures\t: fp asimd sve bf16 i8mm\n")
    assert P.cpu_bf16_flags(info) == {"bf16"}
    info.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx2 fma\n")
    assert P.cpu_bf16_flags(info) == set()
    assert P.cpu_bf16_flags(tmp_path / "absent") == set()
    monkeypatch.setattr(torch.cpu, "get_capabilities", lambda: {"amx_bf16": True, "avx512_bf16": False})
    assert P.cpu_bf16_flags(info) == {"amx_bf16"}  # torch's own probe counts too


def test_cuda_without_a_gpu_is_fp32_and_bad_names(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert P.resolve_precision("auto", "cuda") is None
    with pytest.raises(InputError, match=r"--precision: must be one of auto \| fp32 \| bf16, got 'fp16'"):
        P.resolve_precision("fp16", "cpu")


def _recipe(tmp_path: Path, sampling: str):
    path = tmp_path / "r.yaml"
    path.write_text("evaluator: e.ckpt\nstage0: s.ckpt\nout: o\nevalset: {path: es.json}\ndata: {world: w}\n"
                    f"sampling: {sampling}\n")
    return load_recipe(path)


def test_eval_recipe_precision_and_sampler_keys(tmp_path):
    r = _recipe(tmp_path, "{steps: 20}")
    assert (r.sampling.mode, r.sampling.sampler, r.sampling.steps) == ("auto", default_sampling().sampler, 20)
    assert _recipe(tmp_path, "{precision: fp32, sampler: dpm++2m}").sampling.mode == "fp32"
    assert _recipe(tmp_path, "{sampler: dpm++2m}").sampling.sampler == "dpm++2m"
    assert _recipe(tmp_path, "{bf16: true}").sampling.mode == "bf16"  # the old key
    assert _recipe(tmp_path, "{bf16: false}").sampling.mode == "fp32"
    for sampling, msg in (("{bf16: true, precision: auto}", "not both"),
                          ("{bf16: 1}", 'key "sampling.bf16"'),
                          ("{precision: fp16}", r"sampling.precision must be one of auto \| fp32 \| bf16"),
                          ("{sampler: euler}", r"sampling.sampler must be one of ddim \| ddpm \| dpm\+\+2m")):
        with pytest.raises(InputError, match=msg):
            _recipe(tmp_path, sampling)


def test_training_precision_default_follows_the_machine(cpu_flags, monkeypatch):
    from sceneadapt.training.cli import _trainer_defaults

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    cpu_flags(set())
    assert _trainer_defaults()["precision"] == "32-true"
    cpu_flags({"amx_bf16"})
    assert _trainer_defaults()["precision"] == "bf16-mixed"


def test_cpu_model_name_from_cpuinfo(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel\t\t: 1\nmodel name\t: AMD EPYC\nflags\t: avx2\n")
    assert P.cpu_model_name(info) == "AMD EPYC"  # the name, not the numeric "model" line
    info.write_text("processor\t: 0\nFeatures\t: fp asimd\nModel\t\t: Raspberry Pi 4 Model B Rev 1.4\n")
    assert P.cpu_model_name(info) == "Raspberry Pi 4 Model B Rev 1.4"
    assert P.cpu_model_name(tmp_path / "absent")  # lscpu or the platform: never empty
