"""ContrastiveEvaluator: embeddings, masking, InfoNCE training on the batch format, and a
weights-only Lightning checkpoint round trip."""

from __future__ import annotations

import functools

import lightning as L
import pytest
import torch
from torch.utils.data import DataLoader

from sceneadapt.datamodules.batch import collate_motion
from sceneadapt.errors import InputError
from sceneadapt.metrics.evaluator import ContrastiveEvaluator

T, TEXT_DIM = 24, 16
SMALL = dict(text_dim=TEXT_DIM, width=32, layers=1, heads=2, embed_dim=16, dropout=0.0, lr=3e-3)


def _samples(n: int, n_captions: int = 8, seed: int = 0) -> list[dict]:
    """Clips whose motion pattern is determined by their caption (plus noise and a random length)."""
    g = torch.Generator().manual_seed(seed)
    patterns = torch.randn(n_captions, 263, generator=torch.Generator().manual_seed(99))
    text_embs = torch.randn(n_captions, TEXT_DIM, generator=torch.Generator().manual_seed(98))
    out = []
    for i in range(n):
        c = i % n_captions
        length = int(torch.randint(8, T + 1, (1,), generator=g))
        phase = torch.sin(torch.arange(length)[:, None] * 0.3 + c)
        motion = patterns[c] * phase + 0.3 * torch.randn(length, 263, generator=g)
        out.append({"motion": motion, "text": f"caption {c}", "text_emb": text_embs[c], "tokens": "",
                    "name": f"clip{i}"})
    return out


def _loader(samples: list[dict], batch_size: int, shuffle: bool) -> DataLoader:
    return DataLoader(samples, batch_size=batch_size, shuffle=shuffle,
                      collate_fn=functools.partial(collate_motion, max_frames=T))


@pytest.mark.parametrize("downsample", [1, 2, 4])
def test_embeddings_are_unit_norm_and_ignore_padded_frames(downsample):
    torch.manual_seed(0)
    model = ContrastiveEvaluator(**SMALL, downsample=downsample).eval()
    batch = collate_motion(_samples(4), max_frames=T)
    m = model.embed_motion(batch["motion"], batch["pad_mask"])
    t = model.embed_text(batch["text_emb"])
    assert m.shape == (4, 16) and t.shape == (4, 16)
    torch.testing.assert_close(m.norm(dim=1), torch.ones(4))
    torch.testing.assert_close(t.norm(dim=1), torch.ones(4))
    junk = batch["motion"].clone()
    junk[batch["pad_mask"]] = 50.0
    torch.testing.assert_close(model.embed_motion(junk, batch["pad_mask"]), m, rtol=1e-5, atol=1e-6)
    # a sample's embedding does not depend on the rest of the batch
    torch.testing.assert_close(model.embed_motion(batch["motion"][2:3], batch["pad_mask"][2:3])[0], m[2],
                               rtol=1e-5, atol=1e-6)


def test_loss_treats_same_caption_as_positive_and_skips_captionless_batches():
    torch.manual_seed(0)
    model = ContrastiveEvaluator(**SMALL)
    batch = collate_motion(_samples(6, n_captions=3), max_frames=T)
    loss, top1, _, _ = model.contrastive_loss(batch)
    assert torch.isfinite(loss) and 0.0 <= float(top1) <= 1.0
    batch["text"] = ["", "", "x", "", "", ""]
    assert model.contrastive_loss(batch) is None
    assert model.training_step(batch, 0) is None


def test_training_improves_retrieval_and_checkpoint_round_trips_weights_only(tmp_path):
    torch.manual_seed(0)
    train, val = _samples(64, seed=1), _samples(64, seed=2)
    model = ContrastiveEvaluator(**SMALL)
    before = model.contrastive_loss(collate_motion(val, max_frames=T))[0].item()
    trainer = L.Trainer(max_epochs=3, accelerator="cpu", devices=1, logger=False, enable_progress_bar=False,
                        enable_model_summary=False, default_root_dir=tmp_path, num_sanity_val_steps=0)
    trainer.fit(model, _loader(train, 16, True), _loader(val, 32, False))
    model.eval()
    with torch.no_grad():
        after, top1, _, _ = model.contrastive_loss(collate_motion(val, max_frames=T))
    assert after.item() < 0.7 * before
    assert float(top1) > 0.5  # chance is 1/8
    assert float(trainer.callback_metrics["val/r_precision_top3"]) > 3 / 32
    ckpt = next(tmp_path.rglob("*.ckpt"))
    loaded = ContrastiveEvaluator.load_from_checkpoint(ckpt, weights_only=True, map_location="cpu").eval()
    assert dict(loaded.hparams) == dict(model.hparams)
    batch = collate_motion(val[:5], max_frames=T)
    with torch.no_grad():
        torch.testing.assert_close(loaded.embed_motion(batch["motion"], batch["pad_mask"]),
                                   model.embed_motion(batch["motion"], batch["pad_mask"]))
        torch.testing.assert_close(loaded.embed_text(batch["text_emb"]), model.embed_text(batch["text_emb"]))


def test_text_dim_follows_the_text_encoder_spec():
    assert ContrastiveEvaluator().hparams.text_dim == 384  # "minilm", resolved without loading it
    assert ContrastiveEvaluator(text_encoder="hash:24", width=32, layers=1, heads=2).hparams.text_dim == 24


def test_bad_input():
    model = ContrastiveEvaluator(**SMALL)
    ok_mask = torch.zeros(2, T, dtype=torch.bool)
    with pytest.raises(InputError, match=r"motion must have shape \(B, T, 263\)"):
        model.embed_motion(torch.zeros(2, T, 259), ok_mask)
    with pytest.raises(InputError, match="pad_mask must be bool"):
        model.embed_motion(torch.zeros(2, T, 263), torch.zeros(2, T))
    with pytest.raises(InputError, match="no valid frame"):
        model.embed_motion(torch.zeros(2, T, 263), torch.ones(2, T, dtype=torch.bool))
    bad = torch.zeros(2, T, 263)
    bad[1, 3, 4] = float("nan")
    with pytest.raises(InputError, match="NaN"):
        model.embed_motion(bad, ok_mask)
    with pytest.raises(InputError, match=r"text_emb must have shape \(B, 16\)"):
        model.embed_text(torch.zeros(2, 384))
    with pytest.raises(InputError, match="downsample must be 1, 2 or 4"):
        ContrastiveEvaluator(**SMALL, downsample=3)
    with pytest.raises(InputError, match="at least downsample=4 frames"):
        model.embed_motion(torch.zeros(1, 3, 263), torch.zeros(1, 3, dtype=torch.bool))
