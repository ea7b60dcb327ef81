"""The README's "Adapters on your own model" block, run as written on a user's model with PyTorch's
encoder in both layouts (``batch_first=True`` and the default sequence-first)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch
from torch import nn

from sceneadapt.adapters import CaKeyConfig, infer_spec, inject, load_adapters, save_adapters
from sceneadapt.errors import InputError

README = Path(__file__).resolve().parents[1] / "README.md"
B, T, D, F = 2, 30, 32, 263


class UserModel(nn.Module):
    """A text-to-motion denoiser written without sceneadapt in mind: text token + frames."""

    def __init__(self, batch_first: bool):
        super().__init__()
        self.batch_first = batch_first
        self.inp, self.out = nn.Linear(F, D), nn.Linear(D, F)
        self.cond = nn.Linear(8, D)
        self.time = nn.Embedding(1000, D)
        layer = nn.TransformerEncoderLayer(D, 4, 64, dropout=0.0, batch_first=batch_first)
        self.encoder = nn.TransformerEncoder(layer, 2, enable_nested_tensor=False)

    def forward(self, x_t, t, text):
        tokens = torch.cat([(self.cond(text) + self.time(t))[:, None], self.inp(x_t)], 1)  # (B, 1 + T, D)
        if not self.batch_first:
            return self.out(self.encoder(tokens.transpose(0, 1))[1:].transpose(0, 1))
        return self.out(self.encoder(tokens)[:, 1:])


def readme_block() -> str:
    text = README.read_text()
    section = text[text.index("### Adapters on your own model"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def _inputs():
    g = torch.Generator().manual_seed(0)
    m = torch.zeros(B, T, dtype=torch.bool)
    m[:, ::10] = True
    return dict(x_t=torch.randn(B, T, F, generator=g), t=torch.tensor([3, 700]), text=torch.randn(B, 8, generator=g),
                x_key=torch.randn(B, T, F, generator=g), m=m, pad=torch.zeros(B, T, dtype=torch.bool))


@pytest.mark.parametrize("batch_first", [True, False])
def test_readme_adapter_block_runs_on_both_layouts(batch_first, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    torch.manual_seed(0)
    model = UserModel(batch_first).eval()
    scope = {"my_model": model, **_inputs()}
    with torch.no_grad():
        bare = model(scope["x_t"], scope["t"], scope["text"])
        exec(compile(readme_block(), "README.md", "exec"), scope)
    assert scope["spec"].layout == ("batch_first" if batch_first else "seq_first")
    assert scope["x0"].shape == (B, T, F)
    torch.testing.assert_close(scope["x0"], bare)  # zero-initialised CaKey starts as the identity
    handle = scope["handle"]  # the reloaded one
    assert handle.kinds == ["cakey"] and handle.spec == scope["spec"]
    with torch.no_grad():  # perturb the loaded adapters: they must act on the right tokens of either layout
        for p in handle.parameters():
            p.add_(0.05 * torch.randn_like(p))
        with handle.conditions(t=scope["t"], keyframes=scope["x_key"], key_mask=scope["m"], pad_mask=scope["pad"]):
            adapted = model(scope["x_t"], scope["t"], scope["text"])
    assert (adapted - bare).abs().max() > 1e-4
    handle.remove()


def test_the_same_adapters_agree_across_layouts(tmp_path):
    """One set of CaKey weights on the same network in both layouts gives the same output."""
    torch.manual_seed(0)
    bf, sf = UserModel(True).eval(), UserModel(False).eval()
    sf.load_state_dict(bf.state_dict())
    inp = _inputs()
    h_bf = inject(bf, {"cakey": CaKeyConfig()})
    with torch.no_grad():
        for p in h_bf.parameters():
            p.add_(0.05 * torch.randn_like(p))
    save_adapters(h_bf, tmp_path / "a.safetensors")
    with pytest.raises(InputError, match="runs batch_first=False"):  # the stored spec is checked against the model
        load_adapters(sf, tmp_path / "a.safetensors")
    with pytest.raises(InputError, match="signature mismatch"):  # and the layout is part of what it was trained on
        load_adapters(sf, tmp_path / "a.safetensors", spec=infer_spec(sf))
    # the same weights injected in the other layout (tensor for tensor) give the same function
    h_sf = inject(sf, {"cakey": CaKeyConfig()})
    h_sf.load_state_dict(h_bf.state_dict())
    with torch.no_grad(), h_bf.conditions(t=inp["t"], keyframes=inp["x_key"], key_mask=inp["m"]), \
            h_sf.conditions(t=inp["t"], keyframes=inp["x_key"], key_mask=inp["m"]):
        a = bf(inp["x_t"], inp["t"], inp["text"])
        b = sf(inp["x_t"], inp["t"], inp["text"])
        with h_bf.disabled():
            bare = bf(inp["x_t"], inp["t"], inp["text"])
    assert (a - bare).abs().max() > 1e-4  # the adapters act
    torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)


def test_a_file_refuses_a_backbone_of_another_shape(tmp_path):
    torch.manual_seed(0)
    model = UserModel(True)
    save_adapters(inject(model, {"cakey": CaKeyConfig()}), tmp_path / "a.safetensors")
    other = UserModel(True)
    other.cond = nn.Linear(12, D)  # same blocks and width, another text width
    with pytest.raises(InputError, match="trained on another backbone"):
        load_adapters(other, tmp_path / "a.safetensors")


def test_infer_spec_names_what_it_found():
    from sceneadapt.adapters import infer_spec

    with pytest.raises(InputError, match="nn.TransformerEncoder modules found: none"):
        infer_spec(nn.Linear(3, 3))
