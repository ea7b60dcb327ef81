"""Length-bucketed training batches: the frames a step computes are the clips', not padding.

HumanML3D clips run 2–10 s, so a batch padded to ``max_motion_length`` is mostly padding (the
embedded world's median clip is 80 frames: 69% of a 120-frame batch, 45% of a 196-frame one, are
real frames). :class:`LengthBucketBatchSampler` draws "sortish" batches (the fairseq / Hugging
Face ``SortishSampler`` idea): shuffle all clips, sort each pool of ``pool`` batches by length,
cut it into batches and shuffle the batch order, so a batch holds clips of similar length and the
collate pads only to its longest (``MotionCollate(pad_multiple=...)``). Frames masked out of
attention and losses (``mask_frames``, the masked losses) make a sample's computation the same
whatever the padding; only which clips share a batch changes.

Its random draws come from torch's global generator at each pass, as ``RandomSampler``'s do, so
``ExactResume`` replays a resumed pass exactly.
"""

from __future__ import annotations

from typing import Iterator, Sequence

import numpy as np
import torch
from torch.utils.data import Sampler


class LengthBucketBatchSampler(Sampler[list[int]]):
    """Index batches of similar length.

    Args:
        lengths: ``(N,)`` each sample's (upper-bound) length in frames.
        batch_size: samples per batch.
        drop_last: drop the one short batch (as ``DataLoader(drop_last=True)``).
        pool: batches sorted together; larger pools pad less and mix lengths less (1 = no sorting).

    >>> s = LengthBucketBatchSampler([10, 50, 12, 48, 11, 49], batch_size=2, drop_last=True, pool=3)
    >>> _ = torch.manual_seed(0)
    >>> sorted(sorted(b) for b in s)  # one pool, sorted: lengths (10, 11), (12, 48), (49, 50)
    [[0, 4], [1, 5], [2, 3]]
    """

    def __init__(self, lengths: Sequence[int] | np.ndarray, batch_size: int, drop_last: bool, pool: int = 20):
        if batch_size < 1 or pool < 1:
            raise ValueError("batch_size and pool must be >= 1")
        self.lengths = torch.as_tensor(np.asarray(lengths), dtype=torch.int64)
        self.batch_size, self.drop_last, self.pool = int(batch_size), bool(drop_last), int(pool)

    def __len__(self) -> int:
        n = len(self.lengths)
        return n // self.batch_size if self.drop_last else -(-n // self.batch_size)

    def __iter__(self) -> Iterator[list[int]]:
        gen = torch.Generator()
        gen.manual_seed(int(torch.empty((), dtype=torch.int64).random_().item()))
        order = torch.randperm(len(self.lengths), generator=gen)
        span = self.batch_size * self.pool
        batches: list[torch.Tensor] = []
        for start in range(0, len(order), span):
            chunk = order[start : start + span]
            # stable sort of a random permutation: equal lengths stay in random order
            chunk = chunk[torch.argsort(self.lengths[chunk], stable=True)]
            batches += list(chunk.split(self.batch_size))
        if self.drop_last and batches and len(batches[-1]) < self.batch_size:
            batches.pop()  # only the last pool's last batch can be short
        for i in torch.randperm(len(batches), generator=gen).tolist():
            yield batches[i].tolist()
