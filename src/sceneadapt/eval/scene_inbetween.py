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
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from sceneadapt.eval import protocol as P
from sceneadapt.eval.rows import Role


class SceneInbetween:
    """Runs Table 4 next to an :class:`~sceneadapt.eval.runner.Evaluation`, one replication at a time
    (each replication: every clip of the split, new keyframe phases and sampling seeds)."""

    def __init__(self, recipe, stage0, stage1, stage2, scenes: P.Scenes, log: Callable[[str], None],
                 finish: Callable, device: torch.device, common: dict):
        from sceneadapt.datamodules import TrumansDataModule
        from sceneadapt.eval.evalset import evalset_split
        from sceneadapt.eval.runner import Row

        self.recipe, self.stage0, self.stage1, self.stage2 = recipe, stage0, stage1, stage2
        self.scenes, self.log, self.finish, self.device = scenes, log, finish, device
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

    def _batches(self):
        from sceneadapt.datamodules.trumans import TrumansCollate

        collate = TrumansCollate(self.stage0.max_frames)
        bs = self.recipe.sampling.batch_size
        for start in range(0, len(self.data), bs):
            yield start // bs, collate([self.data[i] for i in range(start, min(start + bs, len(self.data)))])

    def run_replication(self, out: Path, rep: int) -> None:
        from sceneadapt.scene import to_world
        from sceneadapt.stages import sample_keyframe_mask

        if len(self.data) == 0:
            return
        r = self.recipe
        parts: dict[str, list[dict]] = {row.role: [] for row in self.rows}
        seconds = {row.role: 0.0 for row in self.rows}
        for b, batch in self._batches():
            seed = r.protocol.seed * 100_003 + rep * 1009 + b + 77_777
            gt, lengths = batch["motion"], batch["lengths"]
            T = gt.shape[1]
            key_mask = sample_keyframe_mask(lengths, T, r.scene_inbetween.keyframe_stride, generator=torch.Generator().manual_seed(seed))
            grids = batch["scene"]
            place = dict(origin_xz=batch["start_xz"].double(), heading=batch["start_heading"].double(),
                         scale=batch["start_scale"].double(), floor=batch["start_floor"].double())
            sdfs = [self.scenes.sdf(n) for n in batch["scene_name"]]
            with torch.inference_mode():
                gt_j = self.stage0.to_joints(gt.to(self.device)).cpu()
            for row in self.rows:
                t0 = time.perf_counter()
                with torch.inference_mode():
                    if row.role == Role.SCENE_GT:
                        pred = gt_j
                    else:
                        common = dict(self.common, seed=seed)
                        if row.role == Role.STAGE1:
                            x = row.model.sample_inbetween(gt, key_mask, lengths, **common)
                        else:
                            x = row.model.sample_scene(torch.zeros(len(gt), row.model.text_dim), lengths, grids, w_t=0.0,
                                                       w_s=row.w_s, keyframes=gt, key_mask=key_mask, **common)
                        pred = row.model.to_joints(x).cpu()
                seconds[row.role] += time.perf_counter() - t0
                world = to_world(pred.double(), **place).float()
                parts[row.role].append({
                    "lengths": lengths.numpy(), "key_frames": key_mask.sum(1).numpy(),
                    **P.scene_scores(world, lengths, sdfs), **P.coverage_scores(pred, lengths, self.spec),
                    **P.inbetween_scores(pred, gt_j, key_mask, lengths, self.stage0.fps)})
        for row in self.rows:
            rec = P.concat_records(parts[row.role])
            if row.role != Role.SCENE_GT:
                rec["seconds"] = np.array(seconds[row.role])
                row.seconds += seconds[row.role]
            self.finish(out, row, rep, rec, None, None)
        self.log(f"Table 4 replication {rep + 1}: {len(self.data)} scene clips")

    def results(self) -> list[dict[str, Any]]:
        return [row.result() for row in self.rows] if len(self.data) else []

