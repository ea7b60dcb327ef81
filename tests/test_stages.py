"""Stage modules on tiny models and in-memory batches: training, checkpoints, adapter files,
initial identities, guidance equivalences and bad input."""

from __future__ import annotations

from pathlib import Path

import lightning as L
import pytest
import torch
from stage_fakes import FakeDataModule
from tiny_stage_files import TINY, TINY_VIT

from sceneadapt.adapters import LoRAConfig, read_adapter_config
from sceneadapt.datamodules.batch import sample_keyframe_mask
from sceneadapt.diffusion import DiffusionConfig, LossConfig
from sceneadapt.errors import InputError
from sceneadapt.stages import Inbetweening, SceneAware, TextToMotion, load_stage
from sceneadapt.stages.checkpoint import write_checkpoint
from sceneadapt.stages.optim import OptimConfig
from sceneadapt.stages.common import Conditions
from sceneadapt.diffusion.samplers import SamplingOptions


def _fit(module, dm, root: Path, steps: int = 3) -> L.Trainer:
    trainer = L.Trainer(max_steps=steps, default_root_dir=root, logger=False, enable_progress_bar=False,
                        enable_model_summary=False, limit_val_batches=1, num_sanity_val_steps=0,
                        enable_checkpointing=False, gradient_clip_val=1.0)
    trainer.fit(module, dm)
    return trainer


@pytest.fixture(scope="module")
def stage0_ckpt(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("stage0")
    torch.manual_seed(0)
    trainer = _fit(TextToMotion(**TINY), FakeDataModule(), root)
    path = root / "stage0.ckpt"
    trainer.save_checkpoint(path)
    return path


@pytest.fixture(scope="module")
def stage1_adapters(stage0_ckpt, tmp_path_factory) -> Path:
    torch.manual_seed(1)
    m = Inbetweening(base_ckpt=str(stage0_ckpt))
    _fit(m, FakeDataModule(), tmp_path_factory.mktemp("stage1"))
    return m.save_adapter_file(tmp_path_factory.mktemp("ad1") / "stage1.safetensors")


def test_keyframe_mask_has_stride_and_both_ends():
    lengths = torch.tensor([60, 41, 1])
    m = sample_keyframe_mask(lengths, 64, stride=20, generator=torch.Generator().manual_seed(0))
    for b, n in enumerate(lengths.tolist()):
        assert m[b, 0] and m[b, n - 1] and not m[b, n:].any()
        inner = torch.nonzero(m[b, 1 : n - 1]).flatten() + 1
        if len(inner) > 1:
            assert set(torch.diff(inner).tolist()) == {20}


def test_stage0_checkpoint_roundtrip_and_seeded_sampling(stage0_ckpt):
    m = load_stage(stage0_ckpt, TextToMotion)
    assert float(m.std.sum()) == 263.0  # statistics travelled with the checkpoint
    emb = torch.randn(2, 16)
    a = m.sample(Conditions(text_emb=emb), [12, 20], SamplingOptions(steps=4, seed=3, progress=False))
    b = m.sample(Conditions(text_emb=emb), [12, 20], SamplingOptions(steps=4, seed=3, progress=False))
    assert a.shape == (2, 20, 263) and torch.equal(a, b)
    assert a[0, 12:].abs().sum() == 0  # zero past the length


def test_cfg_scale_one_is_the_conditional_prediction(stage0_ckpt):
    m = load_stage(stage0_ckpt, TextToMotion)
    emb = torch.randn(2, 16)
    cfg1 = m.sample(Conditions(text_emb=emb), [10, 10], SamplingOptions(w_t=1.0, steps=3, seed=0, progress=False))
    # guidance 1 through the two-term path: D(∅) + 1·(D(T) − D(∅)) == D(T) up to float error
    from sceneadapt.diffusion import Guidance

    m.guidance = 1.0 + 1e-12
    two_term = m.sample(Conditions(text_emb=emb), [10, 10], SamplingOptions(steps=3, seed=0, progress=False))
    torch.testing.assert_close(cfg1, two_term, atol=1e-4, rtol=1e-4)
    assert Guidance.text(1.0).num_terms == 2


def test_stage1_starts_as_identity_and_trains_only_adapters(stage0_ckpt, tmp_path):
    base = load_stage(stage0_ckpt, TextToMotion)
    m = Inbetweening(base_ckpt=str(stage0_ckpt)).eval()
    x, t = torch.randn(2, 16, 263), torch.tensor([3, 7])
    key = torch.zeros(2, 16, dtype=torch.bool)
    key[:, [0, 8, 15]] = True
    pad = torch.zeros(2, 16, dtype=torch.bool)
    with torch.no_grad():
        ref = base.predict_x0(x, t, torch.zeros(2, 16), pad_mask=pad, uncond=True)
        out = m.denoise(x, t, torch.randn(2, 16, 263), key, pad)
    torch.testing.assert_close(out, ref, atol=1e-6, rtol=0)
    trainable = {n for n, p in m.named_parameters() if p.requires_grad}
    assert trainable and all(n.startswith("handle.") for n in trainable)
    before = {k: v.clone() for k, v in m.backbone.state_dict().items()}
    trainer = _fit(m, FakeDataModule(), tmp_path)
    assert all(torch.equal(before[k], v) for k, v in m.backbone.state_dict().items())  # frozen
    trainer.save_checkpoint(tmp_path / "s1.ckpt")
    sd = torch.load(tmp_path / "s1.ckpt", weights_only=True)["state_dict"]
    assert not any(k.startswith("backbone.") for k in sd) and "mean" in sd  # trainable state only
    again = load_stage(tmp_path / "s1.ckpt", Inbetweening)
    with torch.no_grad():
        torch.testing.assert_close(again.denoise(x, t, x, key, pad), m.eval().denoise(x, t, x, key, pad))


def test_stage1_adapter_file_rebuilds_the_same_model(stage0_ckpt, stage1_adapters):
    a = Inbetweening.from_adapter_file(stage0_ckpt, stage1_adapters)
    b = Inbetweening.from_adapter_file(stage0_ckpt, stage1_adapters)
    key = torch.zeros(1, 20, dtype=torch.bool)
    key[0, [0, 19]] = True
    kf = torch.randn(1, 20, 263)
    ya = a.sample(Conditions(keyframes=kf, key_mask=key), [20], SamplingOptions(steps=3, seed=1, progress=False))
    yb = b.sample(Conditions(keyframes=kf, key_mask=key), [20], SamplingOptions(steps=3, seed=1, progress=False))
    assert torch.equal(ya, yb)
    with pytest.raises(InputError, match="keyframe"):
        a.sample(Conditions(keyframes=kf.masked_fill(key[..., None], float("nan")), key_mask=key), [20], SamplingOptions(steps=2, progress=False))
    with pytest.raises(InputError, match="keyframes"):
        a.sample(Conditions(keyframes=kf[:, :10], key_mask=key), [20], SamplingOptions(steps=2, progress=False))


def test_lora_baseline_trains(stage0_ckpt, tmp_path):
    m = Inbetweening(base_ckpt=str(stage0_ckpt), adapter="lora", lora=LoRAConfig(rank=2))
    _fit(m, FakeDataModule(), tmp_path, steps=2)
    path = m.save_adapter_file(tmp_path / "lora.safetensors")
    assert read_adapter_config(path)["kinds"] == ["lora"]


def test_stage2_identity_at_init_and_w_s_zero_equals_text_cfg(stage0_ckpt, stage1_adapters, tmp_path):
    s1 = Inbetweening.from_adapter_file(stage0_ckpt, stage1_adapters)
    s2 = SceneAware(base_ckpt=str(stage0_ckpt), adapters=str(stage1_adapters), **TINY_VIT).eval()
    x, t = torch.randn(2, 16, 263), torch.tensor([1, 9])
    key = torch.zeros(2, 16, dtype=torch.bool)
    key[:, [0, 15]] = True
    pad = torch.zeros(2, 16, dtype=torch.bool)
    grid = (torch.rand(2, 1, 24, 24, 24) > 0.8).float()
    with torch.no_grad():
        ref = s1.denoise(x, t, x, key, pad)
        out = s2.adapted_call(x, t, torch.zeros(2, 16), True, pad, keyframes=x, key_mask=key,
                              scene=s2.encode_scene(grid), has_scene=torch.ones(2, dtype=torch.bool))
    torch.testing.assert_close(out, ref, atol=1e-6, rtol=0)

    _fit(s2, FakeDataModule(mixed=True), tmp_path, steps=2)  # SceneCo now differs from identity
    s2.eval()
    emb = torch.randn(2, 16)
    dual = s2.sample(Conditions(text_emb=emb, scene=grid), [16, 12], SamplingOptions(w_t=2.0, w_s=0.0, steps=3, seed=5, progress=False))
    no_scene = s2.sample(Conditions(text_emb=emb), [16, 12], SamplingOptions(w_t=2.0, w_s=0.0, steps=3, seed=5, progress=False))
    torch.testing.assert_close(dual, no_scene, atol=1e-5, rtol=1e-5)
    with_scene = s2.sample(Conditions(text_emb=emb, scene=grid), [16, 12], SamplingOptions(w_t=2.0, w_s=2.0, steps=3, seed=5, progress=False))
    assert not torch.allclose(with_scene, dual)

    path = s2.save_adapter_file(tmp_path / "stage2.safetensors")
    cfg = read_adapter_config(path)
    assert cfg["kinds"] == ["cakey", "sceneco"] and "scene_encoder" in cfg["extra_modules"]
    rebuilt = SceneAware.from_adapter_file(stage0_ckpt, path)
    again = rebuilt.sample(Conditions(text_emb=emb, scene=grid), [16, 12], SamplingOptions(w_t=2.0, w_s=2.0, steps=3, seed=5, progress=False))
    torch.testing.assert_close(again, with_scene)


def test_stage2_bad_inputs(stage0_ckpt, stage1_adapters):
    with pytest.raises(InputError, match="SceneCo"):
        SceneAware.from_adapter_file(stage0_ckpt, stage1_adapters)
    s2 = SceneAware(base_ckpt=str(stage0_ckpt), adapters=str(stage1_adapters), **TINY_VIT).eval()
    with pytest.raises(InputError, match="scene grid must be"):
        s2.encode_scene(torch.zeros(1, 1, 16, 16, 16))
    for bad in (-1.0, float("nan")):
        with pytest.raises(InputError, match="w_s"):
            s2.sample(Conditions(text_emb=torch.randn(1, 16)), [8], SamplingOptions(w_s=bad, steps=2, progress=False))
        with pytest.raises(InputError, match="w_t"):
            s2.sample(Conditions(text_emb=torch.randn(1, 16)), [8], SamplingOptions(w_t=bad, steps=2, progress=False))


def test_single_stage_ablation_has_no_cakey(stage0_ckpt, tmp_path):
    m = SceneAware(base_ckpt=str(stage0_ckpt), adapters=None, **TINY_VIT)
    assert m.handle.kinds == ["sceneco"]
    _fit(m, FakeDataModule(mixed=True), tmp_path, steps=2)
    with pytest.raises(InputError, match="without Stage 1"):
        keys = Conditions(text_emb=torch.randn(1, 16), key_mask=torch.ones(1, 8, dtype=torch.bool), keyframes=torch.zeros(1, 8, 263))
        m.sample(keys, [8], SamplingOptions(steps=2, progress=False))


def test_load_stage_refuses_foreign_files(stage0_ckpt, tmp_path):
    junk = tmp_path / "junk.ckpt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="junk.ckpt"):
        load_stage(junk)
    with pytest.raises(InputError, match="expected Inbetweening"):
        load_stage(stage0_ckpt, Inbetweening)
    other = tmp_path / "other.ckpt"
    torch.save({"state_dict": {}, "hyper_parameters": {}, "sceneadapt_class": "Linear"}, other)
    with pytest.raises(InputError, match="not a sceneadapt stage"):
        load_stage(other)
    with pytest.raises(InputError, match="not a Stage 0 checkpoint"):
        Inbetweening(base_ckpt=str(other))


def test_lr_warmup_and_cosine_decay_follow_the_schedule(tmp_path):
    """The learning rate ramps over optim.warmup_steps, then falls by a cosine to optim.min_lr_ratio * lr at max_steps."""
    import math

    MIN_LR_RATIO = OptimConfig().min_lr_ratio

    class Record(L.Callback):
        def __init__(self):
            self.lrs = []

        def on_train_batch_start(self, trainer, *args):
            self.lrs.append(trainer.optimizers[0].param_groups[0]["lr"])

    rec = Record()
    m = TextToMotion(**TINY, optim=OptimConfig(lr=1e-2, warmup_steps=4, decay="cosine"))
    trainer = L.Trainer(max_steps=20, default_root_dir=tmp_path, logger=False, enable_progress_bar=False,
                        enable_model_summary=False, limit_val_batches=0, enable_checkpointing=False, callbacks=[rec])
    trainer.fit(m, FakeDataModule())
    lrs = rec.lrs
    assert len(lrs) == 20
    assert lrs[:4] == pytest.approx([1e-2 * (i + 1) / 4 * (MIN_LR_RATIO + (1 - MIN_LR_RATIO) * 0.5 * (1 + math.cos(math.pi * i / 20)))
                                      for i in range(4)])
    assert all(a >= b for a, b in zip(lrs[4:], lrs[5:]))  # monotone after the warmup
    assert lrs[-1] == pytest.approx(1e-2 * (MIN_LR_RATIO + (1 - MIN_LR_RATIO) * 0.5 * (1 + math.cos(math.pi * 19 / 20))))
    # the paper's default: one constant rate, no scheduler
    assert isinstance(TextToMotion(**TINY).configure_optimizers(), torch.optim.AdamW)


def test_lr_schedule_bad_values():
    with pytest.raises(InputError, match="optim: OptimConfig.decay"):
        TextToMotion(**TINY, optim={"decay": "linear"})
    with pytest.raises(ValueError, match="warmup_steps"):
        OptimConfig(warmup_steps=-1)
    with pytest.raises(InputError, match="max_steps"):
        TextToMotion(**TINY, optim=OptimConfig(decay="cosine")).configure_optimizers()  # no trainer: nowhere to end the decay


def test_keyframe_loss_weight_adds_the_keyframe_rows_term(stage0_ckpt):
    torch.manual_seed(0)
    paper = Inbetweening(base_ckpt=str(stage0_ckpt))
    weighted = Inbetweening(base_ckpt=str(stage0_ckpt), keyframe_loss_weight=5.0, losses=LossConfig(lambda_joints=0.5))
    x0, x0_hat = torch.randn(2, 24, 263), torch.randn(2, 24, 263)
    pad = torch.zeros(2, 24, dtype=torch.bool)
    pad[1, 20:] = True
    key = sample_keyframe_mask(torch.tensor([24, 20]), 24, stride=8, generator=torch.Generator().manual_seed(0))
    base = paper.keyframe_loss(x0, x0_hat, pad, key)
    assert torch.equal(base["loss"], paper.loss(x0, x0_hat, pad)["loss"])  # weight 0: the paper's Stage 0 loss
    w = weighted.keyframe_loss(x0, x0_hat, pad, key)
    rows = key & ~pad
    key_l2 = ((x0_hat - x0) ** 2)[rows].mean()
    j, j_hat = weighted.to_joints(x0), weighted.to_joints(x0_hat)
    key_joints = ((j_hat - j) ** 2).sum(-1)[rows].mean()  # abs root: per-frame joints
    assert torch.allclose(w["key_l2"], key_l2) and torch.allclose(w["key_joints"], key_joints, rtol=1e-4)
    expected = weighted.loss(x0, x0_hat, pad)["loss"] + 5.0 * (key_l2 + 0.5 * key_joints)
    assert torch.allclose(w["loss"], expected, rtol=1e-5)
    # exact keyframes: the extra term vanishes whatever the other frames do
    exact = torch.where(key[..., None], x0, x0_hat)
    e = weighted.keyframe_loss(x0, exact, pad, key)
    assert float(e["key_l2"]) == 0.0 and float(e["key_joints"]) < 1e-10
    with pytest.raises(InputError, match="keyframe_loss_weight"):
        Inbetweening(base_ckpt=str(stage0_ckpt), keyframe_loss_weight=-1.0)


def test_stage2_validation_logs_scene_gain(stage0_ckpt, stage1_adapters, tmp_path):
    """val/scene_gain = loss with the null scene - loss with the scene, val/room_gain = loss with another
    clip's grid - loss with its own: both exactly 0 at the zero-initialised start (SceneCo is the identity),
    non-zero once SceneCo has trained."""
    torch.manual_seed(0)
    s2 = SceneAware(base_ckpt=str(stage0_ckpt), adapters=str(stage1_adapters), **TINY_VIT)
    trainer = L.Trainer(default_root_dir=tmp_path, logger=False, enable_progress_bar=False, enable_model_summary=False,
                        limit_val_batches=1)
    first = trainer.validate(s2, FakeDataModule(mixed=True), verbose=False)[0]
    assert first["val/scene_gain"] == 0.0 and first["val/room_gain"] == 0.0 and first["val/loss"] > 0
    _fit(s2, FakeDataModule(mixed=True), tmp_path, steps=3)
    again = trainer.validate(s2, FakeDataModule(mixed=True), verbose=False)[0]
    assert again["val/scene_gain"] != 0.0 and again["val/room_gain"] != 0.0


def test_stage2_keyframe_free_share_of_scene_samples(stage0_ckpt, stage1_adapters):
    """keyframe_free_prob empties the keyframe mask of that share of scene samples (the sampling case)."""
    x0, lengths = torch.randn(400, 24, 263), torch.full((400,), 24)
    paper = SceneAware(base_ckpt=str(stage0_ckpt), adapters=str(stage1_adapters), **TINY_VIT)
    assert paper._keyframe_inputs(x0, lengths, torch.Generator().manual_seed(0))["key_mask"].any(1).all()
    free = SceneAware(base_ckpt=str(stage0_ckpt), adapters=str(stage1_adapters), keyframe_free_prob=0.25, **TINY_VIT)
    mask = free._keyframe_inputs(x0, lengths, torch.Generator().manual_seed(0))["key_mask"]
    share = float((~mask.any(1)).float().mean())
    assert 0.18 < share < 0.32  # ~25% of 400
    kept = mask[mask.any(1)]
    assert kept[:, 0].all() and kept[:, -1].all()  # the others keep the paper's mask
    with pytest.raises(InputError, match="keyframe_free_prob"):
        SceneAware(base_ckpt=str(stage0_ckpt), adapters=str(stage1_adapters), keyframe_free_prob=1.0, **TINY_VIT)


def test_stage2_endpoint_keys_share_keys_first_and_last_frames_only(stage0_ckpt, stage1_adapters):
    """endpoint_keys_prob keys that share of the keyframed scene samples at their first and last frames only
    (each at its own length); keyframe-free samples stay free."""
    x0 = torch.randn(400, 48, 263)
    lengths = torch.where(torch.arange(400) % 2 == 0, 48, 30)
    ends = SceneAware(base_ckpt=str(stage0_ckpt), adapters=str(stage1_adapters), keyframe_free_prob=0.2,
                      endpoint_keys_prob=0.5, keyframe_stride=10, **TINY_VIT)
    mask = ends._keyframe_inputs(x0, lengths, torch.Generator().manual_seed(0))["key_mask"]
    counts = mask.sum(1)
    two = counts == 2
    assert 0.3 < float(two.float().mean()) < 0.5  # ~0.8 x 0.5 of 400
    assert 0.12 < float((counts == 0).float().mean()) < 0.28
    rows = two.nonzero()[:, 0]
    assert mask[rows, 0].all() and mask[rows, lengths[rows] - 1].all()
    assert (counts[(counts > 0) & ~two] >= 4).all()  # the others keep every-10-frames keyframes
    with pytest.raises(InputError, match="endpoint_keys_prob"):
        SceneAware(base_ckpt=str(stage0_ckpt), adapters=str(stage1_adapters), endpoint_keys_prob=1.0, **TINY_VIT)


def test_rollout_inputs_are_one_ddim_step_of_the_model_from_a_noisier_step(stage0_ckpt):
    torch.manual_seed(0)
    m = Inbetweening(base_ckpt=str(stage0_ckpt), rollout_prob=1.0)
    B, T = 4, 24
    x0 = torch.randn(B, T, 263)
    pad = torch.zeros(B, T, dtype=torch.bool)
    pad[1, 20:] = True
    key = sample_keyframe_mask(torch.tensor([24, 20, 24, 24]), T, stride=8, generator=torch.Generator().manual_seed(0))
    last = m.schedule.num_timesteps - 1
    t = torch.tensor([0, 3, last - 1, last])
    x_t = m.schedule.q_sample(x0, t)
    out = m.rollout_inputs(x0, x_t, t, key, pad, generator=torch.Generator().manual_seed(5))
    assert torch.equal(out[3], x_t[3])  # the last step has no noisier step: its q_sample'd input stays
    # the same draws by hand: the noisier steps s in (t, T-1], q_sample there, the model's x̂0, a DDIM step to t
    g = torch.Generator().manual_seed(5)
    torch.rand(4, generator=g)  # the share draw (all picked at rollout_prob 1)
    ti = t[:3]
    s = ti + 1 + (torch.rand(3, generator=g) * (last - ti)).long()
    assert bool(((s > ti) & (s <= last)).all()) and int(s[2]) == last
    # q_sample's noise is the global RNG's: the rolled inputs differ from x_t and stay finite
    assert torch.isfinite(out).all() and not torch.allclose(out[:3], x_t[:3])
    with torch.no_grad():
        torch.manual_seed(7)
        a = m.rollout_inputs(x0, x_t, t, key, pad, generator=torch.Generator().manual_seed(5))
        torch.manual_seed(7)
        x_s = m.schedule.q_sample(x0[:3], s)
        x0_hat = m.denoise(x_s, s, x0[:3], key[:3], pad[:3])
        eps = m.schedule.eps_from_x0(x_s, s, x0_hat)
        ab = m.schedule.alphas_cumprod[ti].float()[:, None, None]
        expected = ab.sqrt() * x0_hat + (1 - ab).sqrt() * eps
    assert torch.allclose(a[:3], expected, atol=1e-5)
    # rollout_prob 0 (the paper's): the training step's inputs are untouched
    assert Inbetweening(base_ckpt=str(stage0_ckpt)).rollout_prob == 0.0
    with pytest.raises(InputError, match="rollout_prob"):
        Inbetweening(base_ckpt=str(stage0_ckpt), rollout_prob=1.5)


def test_keyframe_loss_edm_t_weighting_is_one_over_c_out_squared(stage0_ckpt, tmp_path):
    torch.manual_seed(0)
    edm = TextToMotion(**{**TINY, "diffusion": DiffusionConfig(steps=20, parameterisation="edm", sigma_data=0.2)})
    base = write_checkpoint(edm, tmp_path / "edm.ckpt")
    uniform = Inbetweening(base_ckpt=str(base), keyframe_loss_weight=2.0)
    weighted = Inbetweening(base_ckpt=str(base), keyframe_loss_weight=2.0, keyframe_loss_t_weighting="edm")
    all_t = torch.arange(20)
    w = weighted.keyframe_t_weights(all_t)
    c_out = weighted.parameterisation.coefficient("c_out", all_t, 1)
    assert torch.allclose(w, c_out.double().pow(-2).float() / c_out.double().pow(-2).float().mean(), rtol=1e-5)
    assert abs(float(w.mean()) - 1.0) < 1e-5 and float(w[0]) > 5 * float(w[-1])  # low noise weighs most
    x0, x0_hat = torch.randn(2, 24, 263), torch.randn(2, 24, 263)
    pad = torch.zeros(2, 24, dtype=torch.bool)
    key = sample_keyframe_mask(torch.tensor([24, 24]), 24, stride=8, generator=torch.Generator().manual_seed(0))
    t = torch.tensor([0, 19])
    u, e = uniform.keyframe_loss(x0, x0_hat, pad, key, t), weighted.keyframe_loss(x0, x0_hat, pad, key, t)
    assert torch.equal(u["key_l2"], e["key_l2"]) and torch.equal(u["key_joints"], e["key_joints"])  # logged unweighted
    b = key.nonzero(as_tuple=True)[0]
    target, pred = x0[key], x0_hat[key]
    row = ((pred - target) ** 2).mean(-1)
    j, j_hat = (weighted.to_joints(r[:, None])[:, 0] for r in (target, pred))
    row = row + weighted.lambda_joints * ((j_hat - j) ** 2).sum(-1).mean(-1)
    expected = weighted.loss(x0, x0_hat, pad)["loss"] + 2.0 * (row * weighted.keyframe_t_weights(t)[b]).mean()
    assert torch.allclose(e["loss"], expected, rtol=1e-5)
    assert torch.equal(u["loss"], uniform.keyframe_loss(x0, x0_hat, pad, key)["loss"])  # uniform ignores t
    # an x0-output base: c_out = 1, both weightings are the paper's
    assert Inbetweening(base_ckpt=str(stage0_ckpt), keyframe_loss_t_weighting="edm").keyframe_t_weights(t) is None
    with pytest.raises(InputError, match="keyframe_loss_t_weighting"):
        Inbetweening(base_ckpt=str(base), keyframe_loss_t_weighting="snr")
