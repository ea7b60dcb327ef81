"""The paper's Table 4: scene-aware inbetweening, Stage 1 (CaKey) against Stage 2 (SceneCo).

Before any text + scene claim, this asks whether SceneCo learned to avoid geometry in the condition it
was trained in (paper §Experiments, "keyframe strides"): scene–motion clips of a TRUMANS split,
keyframes every ``s_k`` frames at the **Stage 2** stride (random phase, first and last frames set, as
training draws them), no text. Three rows share the clips, keyframes and sampling seeds:

- **Ground truth** — the clips themselves (its CFR is the data's own);
- **CaKey (Stage 1)** — inbetweening without the scene;
- **SceneAdapt (Stage 2)** — the same keyframes with the clip's local grid, sampled scene-conditionally:
  dual CFG with ``w_t = 0`` (null text, as trained) and ``w_s`` (default 1, i.e. ``D(∅, S)`` itself).

Each clip's generated canonical motion is placed back with the clip's own transform (start pose, scale,
floor: :func:`sceneadapt.scene.to_world`) and scored against the clip's own scene: CFR / MMP / JCR,
MJPE key / all against the ground truth, foot skating, and grid coverage.

The split is taken by the rule the evaluation set was drawn under (its file's ``config``: ``split_by`` and
the fractions, :func:`~sceneadapt.eval.evalset.evalset_split`; ``"auto"`` for a file that predates them),
so under a room split Table 4's clips are in the held-out rooms, as the other tables' start poses are.

Each clip's sampling seed and keyframe phase are its own (:func:`~sceneadapt.eval.shard.entry_seeds` of the
clip's index, stream :data:`~sceneadapt.eval.shard.TABLE4`), so a batch of one row is a shard any process
can run (:mod:`sceneadapt.eval.shard`).
"""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np
import torch

from sceneadapt.eval import shard as S
from sceneadapt.eval.per_sample import batch_scores
from sceneadapt.eval.registry import Clips
from sceneadapt.eval.rows import Role, Row
from sceneadapt.eval.scenes import Scenes
from sceneadapt.stages.common import Conditions
from sceneadapt.diffusion.samplers import SamplingOptions


class SceneInbetween:
    """Table 4 next to an :class:`~sceneadapt.eval.runner.Evaluation`: per replication, every clip of the split
    with new keyframe phases and sampling seeds; one shard per (row, replication, batch)."""

    def __init__(self, recipe, stage0, stage1, stage2, scenes: Scenes, log: Callable[[str], None],
                 device: torch.device, common: dict):
        from sceneadapt.datamodules import TrumansDataModule
        from sceneadapt.eval.evalset import evalset_split

        self.recipe, self.stage0, self.stage1, self.stage2 = recipe, stage0, stage1, stage2
        self.scenes, self.log, self.device = scenes, log, device
        self.common = common  # steps, sampler, precision: as the evaluation's other rows
        spec = stage2.grid_spec
        frames = int(stage0.max_frames)
        dm = TrumansDataModule(recipe.data.trumans, normalizer={"mean": stage0.mean.cpu(), "std": stage0.std.cpu()},
                               batch_size=recipe.sampling.batch_size, clip_frames=frames, max_frames=frames,
                               clip_stride=recipe.scene_inbetween.clip_stride or frames, grid_extent=spec.flat_extent(),
                               shuffle=False, preprocess_split=recipe.scene_inbetween.split,  # that split's clips only
                               **evalset_split(recipe.evalset.path))  # the evaluation set's split rule
        self.data = dm.dataset(recipe.scene_inbetween.split)
        self.spec = spec
        self.rows = [Row("Ground truth (scene clips)", Role.SCENE_GT, "scene_inbetween"),
                     Row("CaKey (Stage 1)", Role.STAGE1, "scene_inbetween", stage1),
                     Row(f"SceneAdapt (Stage 2, w_s = {recipe.scene_inbetween.w_s:g})", Role.STAGE2, "scene_inbetween", stage2,
                         w_s=recipe.scene_inbetween.w_s)]
        if len(self.data) == 0:
            log(f"Table 4: the {recipe.scene_inbetween.split} split of {recipe.data.trumans} has no scene clips; left out")

    @property
    def has_clips(self) -> bool:
        return len(self.data) > 0

    def _batch(self, b: int, size: int | None = None) -> tuple[range, dict]:
        from sceneadapt.datamodules.trumans import TrumansCollate

        bs = self.recipe.sampling.batch_size
        clips = range(b * bs, min((b + 1) * bs, len(self.data), b * bs + (size or bs)))
        return clips, TrumansCollate(self.stage0.max_frames)([self.data[i] for i in clips])

    def work_items(self, rep: int, steps: int) -> list[S.WorkItem]:
        """Replication ``rep``'s shards: every batch of each row (the ground truth's cost only its scoring)."""
        if not self.has_clips:
            return []
        bs, frames = self.recipe.sampling.batch_size, float(self.stage0.max_frames)
        sizes = [min(bs, len(self.data) - s) for s in range(0, len(self.data), bs)]
        return [S.WorkItem("table4", i, rep, b, f"Table 4: {row.name}",
                           (0.05 if row.role == Role.SCENE_GT else steps * S.guidance_terms(row.role)) * n * frames, n * frames)
                for i, row in enumerate(self.rows) for b, n in enumerate(sizes)]

    def run_part(self, row_index: int, rep: int, b: int, size: int | None = None) -> dict[str, np.ndarray]:
        """Batch ``b`` of row ``row_index`` in replication ``rep``: its per-clip scores (and ``seconds``); ``size``:
        only its first clips (a cost plan's calibration)."""
        from sceneadapt.datamodules.batch import sample_keyframe_mask
        from sceneadapt.scene import to_world

        r, row = self.recipe, self.rows[row_index]
        clips, batch = self._batch(b, size)
        seeds = S.entry_seeds(r.protocol.seed, rep, list(clips), S.TABLE4)
        gt, lengths = batch["motion"], batch["lengths"]
        T = gt.shape[1]
        key_mask = torch.cat([sample_keyframe_mask(lengths[i:i + 1], T, r.scene_inbetween.keyframe_stride,
                                                   generator=torch.Generator().manual_seed(s)) for i, s in enumerate(seeds)])
        place = dict(origin_xz=batch["start_xz"].double(), heading=batch["start_heading"].double(),
                     scale=batch["start_scale"].double(), floor=batch["start_floor"].double())
        sdfs = [self.scenes.sdf(n) for n in batch["scene_name"]]
        with torch.inference_mode():
            gt_j = self.stage0.to_joints(gt.to(self.device)).cpu()
        t0 = time.perf_counter()
        with torch.inference_mode():
            if row.role == Role.SCENE_GT:
                pred = gt_j
            else:
                common = dict(self.common, seed=seeds)
                if row.role == Role.STAGE1:
                    x = row.model.sample(Conditions(keyframes=gt, key_mask=key_mask), lengths, SamplingOptions(**common))
                else:
                    x = row.model.sample(Conditions(scene=batch["scene"], keyframes=gt, key_mask=key_mask), lengths,
                                         SamplingOptions(w_t=0.0, w_s=row.w_s, **common))
                pred = row.model.to_joints(x).cpu()
        seconds = time.perf_counter() - t0
        world = to_world(pred.double(), **place).float()
        part = {"lengths": lengths.numpy(), "key_frames": key_mask.sum(1).numpy(),
                **batch_scores(Clips("scene_inbetween", world, pred, lengths, self.stage0.fps, reference=gt_j, key_mask=key_mask),
                               sdfs, self.spec)}
        if row.role != Role.SCENE_GT:
            part["seconds"] = np.array(seconds)
        return part

    def results(self) -> list[dict[str, Any]]:
        return [row.result() for row in self.rows] if self.has_clips else []
