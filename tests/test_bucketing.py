"""Length-bucketed training batches: every clip once a pass, less padding, the same replay under
torch's seed, batches that still follow the contract, and a loss that weighs each frame alike
however the clips were grouped."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from fixtures_hml import write_hml_dir

from sceneadapt.datamodules.batch import check_batch, collate_motion
from sceneadapt.datamodules.bucketing import LengthBucketBatchSampler
from sceneadapt.datamodules.humanml3d import HumanML3DDataModule
from sceneadapt.diffusion import frame_weight, masked_l2
from sceneadapt.errors import InputError

LENGTHS = np.random.default_rng(0).integers(40, 197, size=203)  # 203: a short last batch


def _padded_share(batches: list[list[int]], lengths: np.ndarray) -> float:
    """Padded frames / all frames when each batch is padded to its longest clip."""
    total = sum(len(b) * lengths[b].max() for b in batches)
    return 1.0 - sum(lengths[b].sum() for b in batches) / total


@pytest.mark.parametrize("drop_last", [False, True])
def test_every_clip_once_a_pass(drop_last):
    sampler = LengthBucketBatchSampler(LENGTHS, batch_size=16, drop_last=drop_last, pool=4)
    batches = list(sampler)
    assert len(batches) == len(sampler) == (12 if drop_last else 13)
    seen = np.concatenate(batches)
    assert len(np.unique(seen)) == len(seen)  # no clip twice
    if drop_last:
        assert all(len(b) == 16 for b in batches) and len(seen) == 192
    else:
        assert sorted(seen.tolist()) == list(range(len(LENGTHS)))


def test_batches_pad_less_than_random_ones():
    torch.manual_seed(0)
    bucketed = list(LengthBucketBatchSampler(LENGTHS, 16, drop_last=True, pool=8))
    unsorted = list(LengthBucketBatchSampler(LENGTHS, 16, drop_last=True, pool=1))
    # uniform lengths in [40, 196]: random batches pad ~40% of their frames; sorted pools of 8 ~7%
    assert _padded_share(unsorted, LENGTHS) > 0.3
    assert _padded_share(bucketed, LENGTHS) < 0.5 * _padded_share(unsorted, LENGTHS)


def test_draws_come_from_torchs_seed():
    sampler = LengthBucketBatchSampler(LENGTHS, 16, drop_last=True, pool=4)
    torch.manual_seed(3)
    first, second = list(sampler), list(sampler)
    torch.manual_seed(3)
    assert list(sampler) == first  # a resumed pass replays (ExactResume restores torch's state)
    assert second != first  # and each pass draws anew


def test_collate_pads_to_the_longest_rounded_up():
    samples = [{"motion": torch.ones(n, 263), "text_emb": torch.zeros(8)} for n in (37, 52, 12)]
    batch = collate_motion(samples, 120, pad_multiple=4)
    check_batch(batch)
    assert batch["motion"].shape == (3, 52, 263)
    assert collate_motion(samples, 120, pad_multiple=5)["motion"].shape[1] == 55
    assert collate_motion(samples, 54, pad_multiple=5)["motion"].shape[1] == 54  # never past max_frames
    assert collate_motion(samples, 120)["motion"].shape[1] == 120


@pytest.fixture(scope="module")
def hml_dir(hml_sample, tmp_path_factory):
    return write_hml_dir(tmp_path_factory.mktemp("hml") / "HumanML3D", hml_sample)


def test_datamodule_bucketed_batches_follow_the_contract(hml_dir, tmp_path):
    dm = HumanML3DDataModule(str(hml_dir.root), batch_size=2, abs_root=True, text_encoder="hash:16",
                             cache_dir=str(tmp_path), bucket_pool=4, drop_last=False)
    dm.setup("fit")
    loader = dm.train_dataloader()
    frames = []
    loss_frames = 2 * float(dm.dataset("train").crop_lengths().mean())
    for batch in loader:
        check_batch(batch)
        assert float(batch["loss_frames"]) == pytest.approx(loss_frames)  # batch_size clips of the mean length
        t = batch["motion"].shape[1]
        assert t % 4 == 0 and t == -(-int(batch["lengths"].max()) // 4) * 4
        frames.append(t)
    assert len(frames) == len(loader)
    val = next(iter(dm.val_dataloader()))
    assert val["motion"].shape[1] == 196  # validation keeps the fixed padding
    assert "loss_frames" not in val  # and its frame means
    with pytest.raises(InputError, match="bucket_pool"):
        HumanML3DDataModule(str(hml_dir.root), text_encoder="hash:16", cache_dir=str(tmp_path), bucket_pool=-1)


def _pass_loss(batches: list[list[int]], err: list[torch.Tensor], weigh: bool) -> float:
    """Σ over a pass's batches of the batch loss (a frame mean, weighed by frames or not)."""
    total = 0.0
    for b in batches:
        longest = max(len(err[i]) for i in b)
        sq = torch.zeros(len(b), longest, 1)
        valid = torch.zeros(len(b), longest, dtype=torch.bool)
        for r, i in enumerate(b):
            sq[r, : len(err[i]), 0], valid[r, : len(err[i])] = err[i], True
        loss = masked_l2(sq, torch.zeros_like(sq), valid)
        total += float(loss * frame_weight(valid, 16 * LENGTHS.mean())) if weigh else float(loss)
    return total


def test_frame_weight_makes_a_pass_independent_of_the_grouping():
    # short clips carry the large errors, as the world's short in-place clips would
    gen = torch.Generator().manual_seed(0)
    err = [torch.rand(n, generator=gen) * (400.0 / n) for n in LENGTHS]
    torch.manual_seed(0)
    bucketed = list(LengthBucketBatchSampler(LENGTHS, 16, drop_last=False, pool=8))
    unsorted = list(LengthBucketBatchSampler(LENGTHS, 16, drop_last=False, pool=1))
    per_frame = float(torch.cat(err).square().sum()) / (16 * LENGTHS.mean())
    # weighed: every grouping sums to the same per-frame total (the expectation a random batch has)
    assert _pass_loss(bucketed, err, weigh=True) == pytest.approx(per_frame, rel=1e-5)
    assert _pass_loss(unsorted, err, weigh=True) == pytest.approx(per_frame, rel=1e-5)
    # frame means alone: sorted batches of short clips count their frames more (the bias removed)
    assert _pass_loss(bucketed, err, weigh=False) > 1.2 * _pass_loss(unsorted, err, weigh=False)


def test_stage_training_loss_is_weighed_only_in_bucketed_batches():
    from tiny_stage_files import TINY

    from sceneadapt.stages import TextToMotion

    m = TextToMotion(**TINY)
    lengths = torch.tensor([12, 20, 8])
    batch = {"motion": torch.randn(3, 20, 263), "pad_mask": torch.arange(20)[None] >= lengths[:, None],
             "lengths": lengths, "text_emb": torch.randn(3, 16)}
    batch["motion"][batch["pad_mask"]] = 0.0
    torch.manual_seed(0)
    plain = m.training_step(batch, 0)
    torch.manual_seed(0)
    weighed = m.training_step({**batch, "loss_frames": torch.tensor(80.0)}, 0)
    assert weighed.item() == pytest.approx(plain.item() * 40 / 80, rel=1e-6)  # 40 valid frames of 80
