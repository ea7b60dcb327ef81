"""benchmarks/bench_cakey_keyframes.py: the table of where CaKey's layers act reads zero off the keyframes for
sparse CaKey (its definition) and sees a dense layer's change there."""

from __future__ import annotations

import sys
from pathlib import Path

import torch

from sceneadapt.adapters import CaKeyAdapter, CaKeyConfig
from sceneadapt.datamodules.batch import sample_keyframe_mask
from sceneadapt.stages import Inbetweening

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import bench_cakey_keyframes as B  # noqa: E402
from tiny_stage_files import write_stage0  # noqa: E402


def test_layer_change_is_zero_off_the_keyframes_only_for_sparse_cakey(tmp_path):
    ckpt = write_stage0(tmp_path / "stage0.ckpt")
    g = torch.Generator().manual_seed(0)
    lengths = torch.tensor([12, 9])
    pad = torch.arange(12)[None] >= lengths[:, None]
    batch = {"motion": torch.randn(2, 12, 263, generator=g).masked_fill(pad[..., None], 0.0), "pad_mask": pad}
    key = sample_keyframe_mask(lengths, 12, 4, generator=g) & ~pad
    rows = {}
    for sparse in (True, False):
        torch.manual_seed(0)
        model = Inbetweening(base_ckpt=str(ckpt), cakey=CaKeyConfig(sparse=sparse)).eval()
        for layer in model.modules():  # away from the zero-initialised identity
            if isinstance(layer, CaKeyAdapter):
                torch.nn.init.normal_(layer.modulator[-1].weight, std=0.05)
        rows[sparse] = B.layer_change(model, batch, key, [0, 10])
    assert all(r["layers"] == 2 and r["key"] > 0 and r["other"] == 0 for r in rows[True])
    assert all(r["key"] > 0 and r["other"] > 0 for r in rows[False])
