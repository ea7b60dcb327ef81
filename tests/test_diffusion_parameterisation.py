"""The denoiser parameterisation: x0 (MDM's) passes the network through; "edm" preconditioning converts
exactly, is EDM's c_skip/c_out/c_in in the VP coordinates, starts as the identity at low noise, travels
in checkpoints and makes adapter files refuse a base of the other kind."""

from __future__ import annotations

import json
from pathlib import Path

import lightning as L
import pytest
import torch
from safetensors import safe_open
from safetensors.torch import save_file
from stage_fakes import FakeDataModule
from tiny_stage_files import TINY, TINY_VIT

from sceneadapt.adapters import read_adapter_config
from sceneadapt.adapters.io import META_KEY, config_path
from sceneadapt.diffusion import DiffusionConfig, DiffusionSchedule, Parameterisation
from sceneadapt.errors import InputError
from sceneadapt.stages import Inbetweening, SceneAware, TextToMotion, load_stage


def tiny(parameterisation: str) -> dict:
    return {**TINY, "diffusion": DiffusionConfig(steps=20, parameterisation=parameterisation)}


def test_x0_passes_the_network_output_through():
    p = Parameterisation("x0", DiffusionSchedule(20))
    x, t = torch.randn(3, 8, 5), torch.tensor([0, 7, 19])
    out = torch.randn(3, 8, 5)
    seen = []
    assert torch.equal(p.x0(lambda inp: seen.append(inp) or out, x, t), out)
    assert seen[0] is x and torch.equal(p.output_from_x0(x, t, out), out)
    assert p.signature() == {"parameterisation": "x0"}


@pytest.mark.parametrize("sigma_data", [1.0, 0.5])
def test_edm_conversion_is_exact_and_matches_edm_in_sigma_coordinates(sigma_data):
    sched = DiffusionSchedule(50)
    p = Parameterisation("edm", sched, sigma_data)
    t = torch.arange(50)
    a, s = sched.sqrt_alphas_cumprod, sched.sqrt_one_minus_alphas_cumprod
    sigma, sd = s / a, sigma_data
    # EDM (Karras et al. 2022, Table 1) on x = x_t / a: D = c_skip x + c_out F(c_in x)
    edm_skip, edm_out, edm_in = sd**2 / (sigma**2 + sd**2), sigma * sd / (sigma**2 + sd**2).sqrt(), 1 / (sigma**2 + sd**2).sqrt()
    for name, want in (("c_skip", edm_skip / a), ("c_out", edm_out), ("c_in", edm_in / a)):
        torch.testing.assert_close(p.coefficient(name, t, 1), want.float(), rtol=1e-5, atol=1e-7)
    g = torch.Generator().manual_seed(0)
    x_t, x0 = torch.randn(50, 6, 4, generator=g), torch.randn(50, 6, 4, generator=g)
    target = p.output_from_x0(x_t, t, x0)  # the network output that yields x0 ...
    torch.testing.assert_close(p.x0(lambda _: target, x_t, t), x0, rtol=1e-5, atol=1e-5)  # ... and does
    out = torch.randn(50, 6, 4, generator=g)
    torch.testing.assert_close(p.output_from_x0(x_t, t, p.x0(lambda _: out, x_t, t)), out, rtol=1e-4, atol=1e-4)
    if sigma_data == 1.0:  # v-prediction: c_in = 1, c_skip = a, c_out = s
        torch.testing.assert_close(p.coefficient("c_in", t, 1), torch.ones(50))
        torch.testing.assert_close(p.coefficient("c_skip", t, 1), a.float())
        torch.testing.assert_close(p.coefficient("c_out", t, 1), s.float())


def test_bad_parameterisation_is_one_clear_error():
    with pytest.raises(InputError, match="parameterisation.*x0 \\| edm"):
        Parameterisation("eps", DiffusionSchedule(10))
    with pytest.raises(InputError, match="sigma_data"):
        Parameterisation("edm", DiffusionSchedule(10), 0.0)
    with pytest.raises(InputError, match="parameterisation"):
        TextToMotion(**{**TINY, "diffusion": {"steps": 20, "parameterisation": "v"}})


def test_edm_is_the_identity_at_low_noise_at_init_and_x0_is_not():
    torch.manual_seed(0)
    x0 = torch.randn(4, 30, 263)
    t = torch.zeros(4, dtype=torch.long)
    emb = torch.randn(4, 16)
    err = {}
    for kind in ("x0", "edm"):
        m = TextToMotion(**tiny(kind)).eval()
        with torch.no_grad():
            x0_hat = m.predict_x0(m.schedule.q_sample(x0, t, torch.zeros_like(x0)), t, emb)
        err[kind] = float(((x0_hat - x0) ** 2).mean() / (x0**2).mean())
    assert err["edm"] < 0.01 and err["x0"] > 0.5, err  # measured: edm 0.003, x0 1.3


def _fit(module, root: Path, steps: int = 2) -> L.Trainer:
    trainer = L.Trainer(max_steps=steps, default_root_dir=root, logger=False, enable_progress_bar=False,
                        enable_model_summary=False, limit_val_batches=1, num_sanity_val_steps=0,
                        enable_checkpointing=False)
    trainer.fit(module, FakeDataModule(mixed=isinstance(module, SceneAware)))
    return trainer


@pytest.fixture(scope="module")
def bases(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("param")
    out = {}
    for kind in ("x0", "edm"):
        torch.manual_seed(0)
        trainer = _fit(TextToMotion(**tiny(kind)), root / kind)
        out[kind] = root / f"{kind}.ckpt"
        trainer.save_checkpoint(out[kind])
    return out


def test_parameterisation_travels_in_checkpoints_and_to_adapted_stages(bases):
    m = load_stage(bases["edm"], TextToMotion)
    assert m.parameterisation.kind == "edm" and m.hparams["diffusion"]["parameterisation"] == "edm"
    assert load_stage(bases["x0"], TextToMotion).parameterisation.kind == "x0"
    assert Inbetweening(base_ckpt=str(bases["edm"])).parameterisation.kind == "edm"
    # an old checkpoint without the key (MDM-era) is x0
    ckpt = torch.load(bases["x0"], weights_only=True)
    del ckpt["hyper_parameters"]["diffusion"]["parameterisation"], ckpt["hyper_parameters"]["diffusion"]["sigma_data"]
    old = bases["x0"].with_name("old.ckpt")
    torch.save(ckpt, old)
    assert load_stage(old, TextToMotion).parameterisation.kind == "x0"


def test_adapter_files_refuse_a_base_of_the_other_parameterisation(bases, tmp_path):
    s1 = Inbetweening(base_ckpt=str(bases["edm"]))
    path = s1.save_adapter_file(tmp_path / "cakey.safetensors")
    assert read_adapter_config(path)["denoiser"] == {"parameterisation": "edm", "sigma_data": 1.0}
    assert Inbetweening.from_adapter_file(bases["edm"], path).parameterisation.kind == "edm"
    with pytest.raises(InputError, match="trained on a base denoiser with .*edm.*this base has .*x0"):
        Inbetweening.from_adapter_file(bases["x0"], path)
    with pytest.raises(InputError, match="edm"):
        SceneAware(base_ckpt=str(bases["x0"]), adapters=str(path), **TINY_VIT)
    # a file written before the entry existed came from an x0 base
    legacy = Inbetweening(base_ckpt=str(bases["x0"])).save_adapter_file(tmp_path / "legacy.safetensors")
    with safe_open(str(legacy), framework="pt") as f:
        tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 (safe_open is not a dict)
        meta = f.metadata()
    config = json.loads(meta[META_KEY])
    del config["denoiser"]
    text = json.dumps(config, indent=2, sort_keys=True)
    save_file(tensors, str(legacy), metadata={META_KEY: text})
    config_path(legacy).write_text(text + "\n")
    assert Inbetweening.from_adapter_file(bases["x0"], legacy).parameterisation.kind == "x0"
    with pytest.raises(InputError, match="parameterisation.*x0"):
        Inbetweening.from_adapter_file(bases["edm"], legacy)
