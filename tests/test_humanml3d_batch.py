"""The shared batch contract (datamodules/batch.py) that every DataModule's collate produces."""

from __future__ import annotations

import pytest
import torch

from sceneadapt.datamodules.batch import MotionCollate, check_batch, collate_motion, lengths_to_pad_mask


def sample(n: int, name: str, text: str = "a person walks", scene: bool = False) -> dict:
    s = {"motion": torch.randn(n, 263), "text": text, "tokens": "a/DET person/NOUN walk/VERB", "name": name,
         "text_emb": torch.zeros(8) if text == "" else torch.ones(8)}  # fmt: skip
    if scene:
        s["scene"] = torch.rand(1, 24, 24, 24)
    return s


def test_pads_masks_and_stacks():
    items = [sample(40, "a"), sample(196, "b"), sample(100, "c", text="")]
    batch = collate_motion(items, 196)
    check_batch(batch)
    assert batch["lengths"].tolist() == [40, 196, 100]
    assert torch.equal(batch["motion"][0, :40], items[0]["motion"])
    assert batch["pad_mask"][0, 40:].all() and not batch["pad_mask"][0, :40].any()
    assert batch["name"] == ["a", "b", "c"] and batch["text"][2] == ""
    assert not batch["has_scene"].any() and "scene" not in batch


def test_mixed_scene_and_text_only_clips():
    items = [sample(60, "scene0", scene=True), sample(50, "prior0")]
    batch = MotionCollate(64)(items)
    check_batch(batch)
    assert batch["has_scene"].tolist() == [True, False]
    assert batch["scene"].shape == (2, 1, 24, 24, 24)
    assert torch.equal(batch["scene"][0], items[0]["scene"]) and not batch["scene"][1].any()


def test_transform_runs_on_the_batch_and_padding_stays_zero():
    items = [sample(10, "a"), sample(20, "b")]
    batch = collate_motion(items, 32, transform=lambda m: m * 2 + 1)
    check_batch(batch)
    assert torch.allclose(batch["motion"][0, :10], items[0]["motion"] * 2 + 1)
    assert not batch["motion"][0, 10:].any() and not batch["motion"][:, 20:].any()


def test_refuses_motions_that_do_not_fit():
    with pytest.raises(ValueError, match="does not fit"):
        collate_motion([sample(200, "long")], 196)
    with pytest.raises(ValueError, match="does not fit"):
        collate_motion([{**sample(10, "w"), "motion": torch.zeros(10, 12)}, sample(10, "x")], 196)


def test_check_batch_catches_contract_breaks():
    good = collate_motion([sample(10, "a"), sample(12, "b")], 16)
    bad_pad = {**good, "motion": good["motion"].clone()}
    bad_pad["motion"][0, 15] = 1.0
    with pytest.raises(AssertionError, match="zero on padded"):
        check_batch(bad_pad)
    with pytest.raises(AssertionError, match="disagrees"):
        check_batch({**good, "pad_mask": lengths_to_pad_mask(good["lengths"] + 1, 16)})
    with pytest.raises(AssertionError, match="null text"):
        check_batch({**good, "text": ["", "b"]})
    with pytest.raises(AssertionError, match="lacks"):
        check_batch({k: v for k, v in good.items() if k != "tokens"})
