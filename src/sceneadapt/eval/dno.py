"""Table 1's optimisation baseline: DNO (diffusion noise optimisation, :mod:`sceneadapt.diffusion.noise_opt`)
on Stage 0's model, each entry's starting noise optimised against its own room's SDF (the one the scene
metrics read) at its start pose, from the seed every row of the entry shares.

The row runs on a seeded subset of each replication's entries (``dno.num_samples``: every iteration is a
sampling run forward and backward, hundreds of times a plain sample's cost), drawn from a stream of its
own so that no other row's entries, seeds or numbers depend on whether it runs. Its seconds per sample are
measured in the same run as the other rows' (the optimisation and the final sample together).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import torch

from sceneadapt.diffusion.noise_opt import NoiseOptConfig, optimise_stage_noise, scene_criterion
from sceneadapt.diffusion.samplers import SamplingOptions
from sceneadapt.eval import shard as S
from sceneadapt.eval.registry import RP_BATCH
from sceneadapt.eval.rows import Role, Row

SUBSET_STREAM = 7  # the subset's seed stream, apart from every other draw of the protocol


@dataclass(frozen=True)
class DNOSpec(NoiseOptConfig):
    """The recipe's ``dno:`` section: whether the row runs, on how many entries per replication, and the
    noise optimisation's settings (:class:`~sceneadapt.diffusion.noise_opt.NoiseOptConfig`'s fields)."""

    enabled: bool = False
    num_samples: int = 32
    replications: int | None = None  # the first N of the protocol's replications (None: all of them)

    def __post_init__(self) -> None:
        try:
            super().__post_init__()
            if self.num_samples < RP_BATCH:  # R-precision ranks batches of that many captions
                raise ValueError(f"num_samples must be >= {RP_BATCH} (R-precision's batch), got {self.num_samples!r}")
            if self.replications is not None and self.replications < 1:
                raise ValueError(f"replications must be >= 1 (or null: all), got {self.replications!r}")
        except ValueError as e:
            raise ValueError(f"dno.{e}") from None

    def replications_of(self, total: int) -> int:
        """How many of the protocol's ``total`` replications the row runs on (the first ones)."""
        return total if self.replications is None else min(self.replications, total)

    def config(self) -> NoiseOptConfig:
        return NoiseOptConfig(**{f.name: getattr(self, f.name) for f in fields(NoiseOptConfig)})

    @property
    def label(self) -> str:
        return f"DNO ({self.iterations} iterations, {self.ddim_steps} DDIM steps, {self.num_samples} entries)"


def dno_row(ev: Any, common: dict[str, Any]) -> Row:
    """The DNO row of an :class:`~sceneadapt.eval.runner.Evaluation` whose Stage 0 model is loaded; ``common``
    the sampling options every generated row shares (DDIM at ``dno.ddim_steps`` replaces its sampler)."""
    from sceneadapt.stages.common import Conditions  # here: the recipe reads DNOSpec without loading the stages

    spec, s0 = ev.recipe.dno, ev.stage0
    config = spec.config()

    def sample(b: dict) -> torch.Tensor:
        entries = [ev.real.entries[i] for i in b["chunk"]]
        starts = torch.tensor([[e.x, e.z, e.heading] for e in entries])
        # the runner samples under inference mode; the optimisation needs autograd back
        with torch.inference_mode(False), torch.enable_grad():
            criterion = scene_criterion(s0, [ev.scenes.sdf(e.scene) for e in entries], starts, b["lengths"], config)
            run = SamplingOptions(w_t=ev.recipe.sampling.w_t, seed=b["seed"], **common)
            result = optimise_stage_noise(s0, Conditions(text_emb=b["text"]), b["lengths"], run, config, criterion, progress=False)
        return result.x

    return Row(spec.label, Role.DNO, "scene", s0, source=ev.recipe.stage0, sample=sample)


def dno_subset(ev: Any, rep: int) -> np.ndarray:
    """Replication ``rep``'s DNO entries: ``dno.num_samples`` of its entries (sorted), from their own stream."""
    ids, _ = ev.replication_entries(rep, ev.num_per_replication())
    rng = np.random.default_rng([ev.recipe.protocol.seed, rep, SUBSET_STREAM])
    return np.sort(rng.choice(ids, min(ev.recipe.dno.num_samples, len(ids)), replace=False))


def dno_chunk(ev: Any, rep: int, chunk: np.ndarray, seeds: list[int]) -> tuple[np.ndarray, list[int]]:
    """The entries of batch ``chunk`` (and their seeds) that the DNO row runs on."""
    keep = np.isin(chunk, dno_subset(ev, rep))
    return chunk[keep], [s for s, k in zip(seeds, keep) if k]


def dno_items(ev: Any, row: int, rep: int, chunks: list[np.ndarray]) -> list[S.WorkItem]:
    """The DNO row's shards of replication ``rep``: the batches holding some of its entries, each costed as
    ``iterations`` forward-and-backward sampling runs (about three forward runs each) plus the final one."""
    spec = ev.recipe.dno
    if rep >= spec.replications_of(ev.recipe.protocol.replications):
        return []
    subset, items = dno_subset(ev, rep), []
    for b, chunk in enumerate(chunks):
        mine = chunk[np.isin(chunk, subset)]
        if len(mine):
            f = S.batch_frames(ev.real.lengths[mine])
            runs = 3 * spec.iterations + 1
            items.append(S.WorkItem("scene", row, rep, b, spec.label, runs * spec.ddim_steps * S.guidance_terms(Role.STAGE0) * f, f))
    return items
