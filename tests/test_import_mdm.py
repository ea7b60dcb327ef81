"""``import-mdm``: MDM's released state dict (its key names and shapes) -> a Stage 0 checkpoint whose
backbone computes what MDM's network computes.

The reference below is written from the architecture's equations (docs/facts.md §2.1), not from
MDM's code or ours: sequence-first tokens, ``emb_policy`` add, the sinusoidal table, a post-norm
encoder with multi-head attention spelled out, GELU feed-forward.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from sceneadapt.commands import main
from sceneadapt.diffusion.samplers import SamplingOptions
from sceneadapt.errors import InputError
from sceneadapt.stages import TextToMotion, load_stage
from sceneadapt.stages.common import Conditions
from sceneadapt.stages.import_mdm import import_mdm

D, LAYERS, FF, NFEATS, CLIP_DIM, HEADS, MAX_LEN = 512, 8, 1024, 263, 512, 4, 5000


def sinusoid_f32(max_len: int, d: int) -> torch.Tensor:
    """PE[p, 2i] = sin(p * 10000^(-2i/d)), PE[p, 2i+1] = cos(...), in float32 as a float32 model holds it."""
    p = torch.arange(max_len, dtype=torch.float32)[:, None]
    freq = torch.exp(torch.arange(0, d, 2, dtype=torch.float32) * (-math.log(10000.0) / d))
    pe = torch.zeros(max_len, d)
    pe[:, 0::2], pe[:, 1::2] = torch.sin(p * freq), torch.cos(p * freq)
    return pe


def mdm_state_dict(seed: int = 0) -> dict[str, torch.Tensor]:
    """Random weights under MDM's exact key names and shapes (humanml_trans_enc_512)."""
    g = torch.Generator().manual_seed(seed)

    def lin(out_f: int, in_f: int) -> tuple[torch.Tensor, torch.Tensor]:
        bound = 1 / math.sqrt(in_f)
        return (torch.rand(out_f, in_f, generator=g) * 2 - 1) * bound, (torch.rand(out_f, generator=g) * 2 - 1) * bound

    sd: dict[str, torch.Tensor] = {}

    def put(name: str, out_f: int, in_f: int) -> None:
        sd[f"{name}.weight"], sd[f"{name}.bias"] = lin(out_f, in_f)

    pe = sinusoid_f32(MAX_LEN, D)[:, None, :]  # MDM stores (max_len, 1, d), twice
    sd["sequence_pos_encoder.pe"] = pe
    sd["embed_timestep.sequence_pos_encoder.pe"] = pe.clone()
    put("embed_timestep.time_embed.0", D, D)
    put("embed_timestep.time_embed.2", D, D)
    put("input_process.poseEmbedding", D, NFEATS)
    for i in range(LAYERS):
        p = f"seqTransEncoder.layers.{i}."
        sd[p + "self_attn.in_proj_weight"], sd[p + "self_attn.in_proj_bias"] = lin(3 * D, D)
        put(p + "self_attn.out_proj", D, D)
        put(p + "linear1", FF, D)
        put(p + "linear2", D, FF)
        for n in ("norm1", "norm2"):
            sd[p + n + ".weight"] = 1 + 0.1 * torch.randn(D, generator=g)
            sd[p + n + ".bias"] = 0.1 * torch.randn(D, generator=g)
    put("embed_text", D, CLIP_DIM)
    put("output_process.poseFinal", NFEATS, D)
    return sd


def reference_forward(sd, x, t, text, frame_pad=None):
    """MDM's equations in float64. x: (B, 263, 1, T) (MDM's layout); t: (B,); text: (B, 512);
    frame_pad: (B, T) True = padded frame (MDM's ``--mask_frames``). Returns (B, 263, 1, T)."""
    sd = {k: v.double() for k, v in sd.items()}
    x, text = x.double(), text.double()
    B, nf, _, T = x.shape
    L, dh = T + 1, D // HEADS
    pe = sd["sequence_pos_encoder.pe"][:, 0]

    def linear(h, name):
        return h @ sd[name + ".weight"].T + sd[name + ".bias"]

    def layer_norm(h, name):
        mu, var = h.mean(-1, keepdim=True), h.var(-1, unbiased=False, keepdim=True)
        return (h - mu) / torch.sqrt(var + 1e-5) * sd[name + ".weight"] + sd[name + ".bias"]

    time = linear(F.silu(linear(pe[t], "embed_timestep.time_embed.0")), "embed_timestep.time_embed.2")  # (B, d)
    token0 = (time + linear(text, "embed_text"))[None]  # emb_policy "add": (1, B, d)
    frames = linear(x.permute(3, 0, 1, 2).reshape(T, B, nf), "input_process.poseEmbedding")  # (T, B, d)
    h = torch.cat([token0, frames]) + pe[:L, None, :]  # sequence-first (L, B, d)
    bias = torch.zeros(B, 1, 1, L, dtype=torch.float64)
    if frame_pad is not None:
        keys_pad = torch.cat([torch.zeros(B, 1, dtype=torch.bool), frame_pad], 1)
        bias = bias.masked_fill(keys_pad[:, None, None, :], float("-inf"))
    for i in range(LAYERS):
        p = f"seqTransEncoder.layers.{i}."
        q, k, v = (h @ sd[p + "self_attn.in_proj_weight"].T + sd[p + "self_attn.in_proj_bias"]).chunk(3, -1)
        q, k, v = (z.reshape(L, B, HEADS, dh).permute(1, 2, 0, 3) for z in (q, k, v))  # (B, H, L, dh)
        att = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(dh) + bias, -1) @ v
        att = att.permute(2, 0, 1, 3).reshape(L, B, D)
        h = layer_norm(h + linear(att, p + "self_attn.out_proj"), p + "norm1")  # post-norm
        h = layer_norm(h + linear(F.gelu(linear(h, p + "linear1")), p + "linear2"), p + "norm2")
    out = linear(h[1:], "output_process.poseFinal")  # (T, B, 263)
    return out.reshape(T, B, nf, 1).permute(1, 2, 3, 0)


@pytest.fixture(scope="module")
def mdm_files(tmp_path_factory):
    root = tmp_path_factory.mktemp("mdm")
    sd = mdm_state_dict()
    torch.save(sd, root / "model000475000.pt")
    rng = np.random.default_rng(0)
    np.save(root / "Mean.npy", rng.normal(size=263).astype(np.float32))
    np.save(root / "Std.npy", rng.uniform(0.5, 2.0, size=263).astype(np.float32))
    return root, sd


def _inputs(B=3, T=17, seed=1):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(B, NFEATS, 1, T, generator=g)
    t = torch.tensor([0, 517, 999])[:B]
    text = torch.randn(B, CLIP_DIM, generator=g)
    return x, t, text


def test_imported_backbone_equals_the_reference_equations(mdm_files, tmp_path):
    root, sd = mdm_files
    ckpt = import_mdm(root / "model000475000.pt", tmp_path / "stage0.ckpt", stats=root)
    model = load_stage(ckpt, TextToMotion)
    assert not model.abs_root and not model.mask_frames and model.text_encoder_name == "clip:ViT-B/32"
    assert model.schedule.num_timesteps == 1000
    np.testing.assert_array_equal(model.mean.numpy(), np.load(root / "Mean.npy"))
    x, t, text = _inputs()
    with torch.no_grad():
        ours = model.backbone(x[:, :, 0].transpose(1, 2), t, text).transpose(1, 2)[:, :, None]  # -> MDM layout
    ref = reference_forward(sd, x, t, text)
    assert ref.abs().max() > 0.1  # a real signal, not a vanishing one
    torch.testing.assert_close(ours.double(), ref, atol=1e-5, rtol=0)


def test_masked_frames_variant_equals_the_reference(mdm_files, tmp_path):
    root, sd = mdm_files
    ckpt = import_mdm(root / "model000475000.pt", tmp_path / "stage0.ckpt", stats=root, mask_frames=True,
                      diffusion_steps=50)
    model = load_stage(ckpt)
    assert model.mask_frames and model.schedule.num_timesteps == 50
    x, t, text = _inputs()
    pad = torch.zeros(3, 17, dtype=torch.bool)
    pad[1, 12:] = True
    pad[2, 5:] = True
    with torch.no_grad():
        ours = model.backbone(x[:, :, 0].transpose(1, 2), t.clamp(max=49), text, pad_mask=pad).transpose(1, 2)[:, :, None]
    ref = reference_forward(sd, x, t.clamp(max=49), text, frame_pad=pad)
    torch.testing.assert_close(ours.double(), ref, atol=1e-5, rtol=0)


def test_text_encoder_given_at_load_time(mdm_files, tmp_path):
    root, _ = mdm_files
    ckpt = import_mdm(root / "model000475000.pt", tmp_path / "stage0.ckpt", stats=root)
    with pytest.raises(InputError, match="ViT-B/32 without a local copy"):
        load_stage(ckpt).encode_text(["a person walks"])
    model = load_stage(ckpt, text_encoder="hash:512")  # any 512-d encoder fits the backbone
    assert model.encode_text(["a person walks"]).shape == (1, 512)
    with pytest.raises(InputError, match="384-d embeddings"):
        load_stage(ckpt, text_encoder="hash:384")


def test_cli_reports_each_unknown_and_missing_key(mdm_files, tmp_path, capsys):
    root, sd = mdm_files
    bad = dict(sd)
    del bad["embed_text.bias"], bad["seqTransEncoder.layers.3.linear2.weight"]
    bad["extra_head.weight"] = torch.zeros(2)
    torch.save(bad, tmp_path / "bad.pt")
    rc = main(["import-mdm", str(tmp_path / "bad.pt"), "--stats", str(root), "--out", str(tmp_path / "x.ckpt")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and not (tmp_path / "x.ckpt").exists()
    assert any(line.endswith("unknown key extra_head.weight") for line in err)
    assert any(line.endswith("missing key embed_text.bias") for line in err)
    assert any(line.endswith("missing key seqTransEncoder.layers.3.linear2.weight") for line in err)
    assert len(err) == 3


def test_cli_writes_a_checkpoint_generate_can_use(mdm_files, tmp_path, capsys):
    root, _ = mdm_files
    out = tmp_path / "stage0.ckpt"
    assert main(["import-mdm", str(root / "model000475000.pt"), "--stats", str(root), "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    model = load_stage(out, text_encoder="hash:512")
    x = model.sample(Conditions(text_emb=model.encode_text(["a person waves"])), [8], SamplingOptions(steps=2, progress=False, seed=0))
    assert x.shape == (1, 8, 263) and torch.isfinite(x).all()


def test_refuses_a_pickled_file(tmp_path, mdm_files):
    root, _ = mdm_files

    import argparse  # an object torch.load could only restore by unpickling code

    torch.save({"model": argparse.Namespace(a=1)}, tmp_path / "evil.pt")
    with pytest.raises(InputError, match="not a readable weights file"):
        import_mdm(tmp_path / "evil.pt", tmp_path / "x.ckpt", stats=root)
