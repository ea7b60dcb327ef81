"""One evaluation: load everything a recipe names (its models as method rows: :mod:`sceneadapt.eval.model_rows`),
then run its shards, each one batch of one method row in one replication (:mod:`sceneadapt.eval.shard`), scoring
per sample; :mod:`sceneadapt.eval.assemble` joins the shards' records into the rows' per-sample files and metrics.

Protocol (docs/facts.md §5.2, scaled by the recipe): each replication draws ``num_samples``
evaluation-set entries without replacement (seeded by ``(seed, r)``); every method row sees the
same entries, lengths (the ground-truth segment's, at most the model's 196 frames), batches and
sampling seeds (common random numbers, so differences between rows are not sampling noise of the
starting noise); each entry's seed is its own (:func:`~sceneadapt.eval.shard.entry_seeds`), so a sample
does not depend on its batch mates, nor on how many processes share the run. Table 1 rows generate from the caption and, for SceneAdapt rows, the entry's local
occupancy grid; the clip's frame 0 is placed at the entry's start pose. Table 3 rows inbetween the
ground-truth clip of the same entry from keyframes every ``keyframe_stride`` frames (random phase,
first and last frames always), with no text: the same input for imputation, LoRA, CondMDI and CaKey,
as Stage 1 is trained with the null text.
"""

from __future__ import annotations

import copy
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch

from sceneadapt.datamodules.batch import lengths_to_pad_mask
from sceneadapt.eval import shard as S
from sceneadapt.eval.data import load_real_clips, pad_clips, rel_joints, to_relative
from sceneadapt.eval.dno import dno_chunk, dno_items
from sceneadapt.eval.embedders import load_embedder
from sceneadapt.eval.model_rows import add_model_rows
from sceneadapt.eval.per_sample import batch_scores
from sceneadapt.eval.recipe import DEFAULT_MAX_FRAMES, EvalRecipe
from sceneadapt.eval.registry import Clips
from sceneadapt.eval.rows import Role, Row
from sceneadapt.eval.scenes import Scenes, other_room_partners, place_in_scene
from sceneadapt.motion.skeleton import FPS
from sceneadapt.scene import LocalGridSpec


class Evaluation:
    """Build with :meth:`load` (every input checked, nothing written), then :meth:`run`."""

    def __init__(self, recipe: EvalRecipe, device: str = "cpu", log: Callable[[str], None] = print):
        self.recipe, self.device, self.log = recipe, torch.device(device), log
        self.notes: list[str] = []
        self.timings: dict[str, float] = {}
        self.scene_ib = None  # Table 4's runner, set by work_items when the recipe has it

    # ------------------------------------------------------------------ loading
    def load(self, embedder: bool = True) -> "Evaluation":
        """Load the evaluator (unless ``embedder`` is False: a cost plan that samples only) and every model row."""
        from sceneadapt.stages import TextToMotion, load_stage

        r, t0 = self.recipe, time.perf_counter()
        self.scene_rows: list[Row] = []
        self.inbetween_rows: list[Row] = []
        self.grid_spec = LocalGridSpec()  # the grid coverage is measured against (the SceneAdapt model's, below)
        self.stage0 = None
        self.embedder = None if r.evaluator is None or not embedder else load_embedder(r.evaluator.kind, r.evaluator.path)
        if r.stage0 is None:  # a world check: real-motion rows only
            self.timings["load_models_s"] = time.perf_counter() - t0
            return self
        self.stage0 = load_stage(r.stage0, TextToMotion).to(self.device)
        from sceneadapt.precision import resolve_precision

        amp = resolve_precision(r.sampling.mode, self.device, "sampling.precision")
        common = dict(steps=r.sampling.steps, sampler=r.sampling.sampler, spacing=r.sampling.spacing,
                      guidance_interval=r.sampling.guidance_interval, keyframe_warp=r.sampling.keyframe_warp,
                      anchor_start=r.sampling.anchor_start,
                      progress=False, autocast_dtype=amp)
        self.common = common  # every generated row samples alike (Table 4 too)
        add_model_rows(self, common)
        if r.probes.enabled and any(row.role == Role.SCENEADAPT for row in self.scene_rows):
            r.probes.check_inside(self.grid_spec)  # a box the grid cannot hold: refused before anything runs
        self.timings["load_models_s"] = time.perf_counter() - t0
        return self

    def load_data(self) -> "Evaluation":
        """Evaluation set (built when missing), ground-truth clips, scenes, text and real embeddings."""
        from sceneadapt.eval.evalset import build_evalset, load_evalset, write_evalset

        r, t0 = self.recipe, time.perf_counter()
        if not Path(r.evalset.path).exists():
            self.log(f"building the evaluation set {r.evalset.path} ...")
            Path(r.evalset.path).parent.mkdir(parents=True, exist_ok=True)
            write_evalset(r.evalset.path, build_evalset(r.data.humanml3d, r.data.trumans, num=r.evalset.num, seed=r.evalset.seed,
                                                   split=r.evalset.split))
        entries = load_evalset(r.evalset.path)
        self.max_frames = r.protocol.max_frames or (self.stage0.max_frames if self.stage0 is not None else DEFAULT_MAX_FRAMES)
        self.real = load_real_clips(r.data.humanml3d, entries, r.evalset.split, self.max_frames, r.protocol.num_samples)
        if self.real.dropped:
            self.notes.append(f"{self.real.dropped} evaluation-set entries have no clip in the HumanML3D "
                              f"{r.evalset.split} index (length filter) and were left out.")
        self.scenes = Scenes(r.data.trumans, self.device)
        ents = self.real.entries
        self.partners = other_room_partners(ents)  # whose grid the D(∅,S′) row gets
        if (self.partners < 0).any() and any(row.role == Role.SCENE_TERM_OTHER for row in self.scene_rows):
            self.scene_rows = [row for row in self.scene_rows if row.role != Role.SCENE_TERM_OTHER]
            self.notes.append("D(∅,S′) (another room's grid): not evaluated, every entry is in the same room.")
        self.real_joints = [rel_joints(torch.from_numpy(f)) for f in self.real.features]  # canonical (L, 22, 3)
        if self.stage0 is not None:
            with torch.inference_mode():
                self.gen_text = self.stage0.encode_text([e.caption for e in ents]).cpu()
        if self.embedder is not None:
            self.eval_text = self.embedder.text([e.caption for e in ents], [e.tokens for e in ents])
            feats, lengths = pad_clips(self.real.features)
            self.real_emb = self.embedder.motion(feats, lengths)
            tf, tl = pad_clips(self.real.train_features)
            self.train_emb = self.embedder.motion(tf, tl)
        self.timings["load_data_s"] = time.perf_counter() - t0
        return self

    # ------------------------------------------------------------------ shards
    def replication_entries(self, rep: int, n: int) -> tuple[np.ndarray, np.random.Generator]:
        """Replication ``rep``'s ``n`` entries (sorted indices into the evaluation set, drawn without replacement
        from ``protocol.seed`` and ``rep``) and the generator that drew them (the real rows draw on from it)."""
        rng = np.random.default_rng([self.recipe.protocol.seed, rep])
        return np.sort(rng.choice(len(self.real.entries), n, replace=False)), rng

    def num_per_replication(self) -> int:
        return min(self.recipe.protocol.num_samples, len(self.real.entries))

    def batches(self, ids: np.ndarray, rep: int):
        """``(b, chunk, seeds)``: the entries sorted by length cut into ``batch_size`` chunks
        (:func:`~sceneadapt.eval.shard.length_batches`), each entry with its own sampling seed."""
        r = self.recipe
        for b, chunk in enumerate(S.length_batches(ids, self.real.lengths, r.sampling.batch_size)):
            yield b, chunk, S.entry_seeds(r.protocol.seed, rep, chunk)

    def work_items(self) -> list[S.WorkItem]:
        """Every shard of the run in the order one process runs them (replication by replication: the real rows,
        Table 1's rows batch by batch, Table 3's, Table 4's; the probes last), with their estimated costs."""
        r, n = self.recipe, self.num_per_replication()
        if n < r.protocol.num_samples:
            self.notes.append(f"num_samples {r.protocol.num_samples} > {len(self.real.entries)} usable entries: "
                              f"each replication uses all {n}.")
        self.scene_ib = self._scene_inbetween()
        steps, items = r.sampling.steps, []
        for rep in range(r.protocol.replications):
            ids, _ = self.replication_entries(rep, n)
            chunks = [chunk for _, chunk, _ in self.batches(ids, rep)]
            frames = [S.batch_frames(self.real.lengths[c]) for c in chunks]
            if r.real_motion:
                items.append(S.WorkItem("real", -1, rep, -1, "real motion", 0.05 * sum(frames), sum(frames)))
            for kind, rows in (("scene", self.scene_rows), ("inbetween", self.inbetween_rows)):
                for i, row in enumerate(rows):
                    if row.role == Role.DNO:  # only the batches holding its subset (eval/dno.py)
                        items += dno_items(self, i, rep, chunks)
                        continue
                    terms = S.guidance_terms(row.role)
                    items += [S.WorkItem(kind, i, rep, b, row.name, steps * terms * f, f) for b, f in enumerate(frames)]
            if self.scene_ib is not None:
                items += self.scene_ib.work_items(rep, steps)
        if r.probes.enabled and any(row.role == Role.SCENEADAPT for row in self.scene_rows):
            runs, T = 9, r.probes.seconds * 20  # ~9 sampling runs of probes.num starts (eval/probes.py)
            items.append(S.WorkItem("probes", -1, -1, -1, "probes", runs * 3 * steps * r.probes.num * T))
        return items

    def run_item(self, item: S.WorkItem) -> tuple[dict[str, dict[str, np.ndarray]], dict]:
        """One shard's parts (per-sample arrays by part name) and JSON info; the same in any process."""
        if item.kind == "real":
            return self._real_parts(item.rep), {}
        if item.kind == "probes":
            return {}, {"rows": self._sampled_probes()}
        if item.kind == "table4":
            return {"part": self.scene_ib.run_part(item.row, item.rep, item.batch)}, {}
        ids, _ = self.replication_entries(item.rep, self.num_per_replication())
        _, chunk, seeds = list(self.batches(ids, item.rep))[item.batch]
        if item.kind == "scene":
            row = self.scene_rows[item.row]
            chunk, seeds = dno_chunk(self, item.rep, chunk, seeds) if row.role == Role.DNO else (chunk, seeds)
            return {"part": self._scene_part(row, chunk, seeds)}, {}
        return {"part": self._inbetween_part(self.inbetween_rows[item.row], chunk, seeds)}, {}

    def _scene_inbetween(self):
        """Table 4's runner when the recipe has both a Stage 1 CaKey file and a SceneAdapt file, else None."""
        from sceneadapt.eval.scene_inbetween import SceneInbetween

        r = self.recipe
        stage1 = next((x for x in self.inbetween_rows if x.role == Role.CAKEY), None)
        stage2 = next((x for x in self.scene_rows if x.role == Role.SCENEADAPT), None)
        if not (r.scene_inbetween.enabled and stage1 and stage2):
            return None
        return SceneInbetween(r, self.stage0, stage1.model, stage2.model, self.scenes, self.log, self.device, self.common)

    def _sampled_probes(self) -> list[dict]:
        """The probes that sample (obstacle, turned room, furniture only): :func:`~sceneadapt.eval.probes.evaluation_probes`
        shown only the SceneAdapt row, so it runs no paired difference (that one reads the merged records)."""
        from sceneadapt.eval.probes import evaluation_probes

        view = copy.copy(self)
        view.scene_rows = [row for row in self.scene_rows if row.role == Role.SCENEADAPT]
        view.scenes = self.scenes.on("cpu")  # the probes add their boxes to the grids on the CPU
        return evaluation_probes(view, None)

    def _real_parts(self, rep: int) -> dict[str, dict[str, np.ndarray]]:
        """Replication ``rep``'s real-motion rows: ``real`` (and, with an evaluator, its ``train_ref`` FID
        reference, the two degradations ``shuffled`` / ``time_shuffled`` and, with inbetweening rows, ``gt``)."""
        r, ents = self.recipe, self.real.entries
        ids, rng = self.replication_entries(rep, self.num_per_replication())
        lengths = torch.from_numpy(self.real.lengths[ids])
        T = int(lengths.max())
        joints = torch.zeros(len(ids), T, 22, 3)
        for k, i in enumerate(ids):
            joints[k, : len(self.real_joints[i])] = self.real_joints[i]
        world = place_in_scene(joints, [ents[i] for i in ids])
        rec = {"entry": ids, "lengths": lengths.numpy(), **self._placement(ids), **self._room_scores(world, joints, lengths, ids)}
        if r.save_joints:
            rec["world_joints"] = world.numpy()
        if self.embedder is None:  # a world check: scene metrics only
            return {"real": rec}
        train_ids = rng.choice(len(self.train_emb), min(len(ids), len(self.train_emb)), replace=False)
        rec.update(motion_emb=self.real_emb[ids], text_emb=self.eval_text[ids])
        parts = {"real": rec, "train_ref": {"motion_emb": self.train_emb[train_ids]}}
        # Two degradations of the same clips, both against the training reference as the real row:
        # every feature channel permuted across all frames of all clips (per-channel marginals kept, the
        # body's structure lost), and each clip's frames permuted in time (poses kept, motion lost).
        clips = [self.real.features[i] for i in ids]
        flat = np.concatenate(clips)
        flat = np.take_along_axis(flat, np.argsort(rng.random(flat.shape), axis=0), axis=0)
        mixed = np.split(flat, np.cumsum([len(c) for c in clips])[:-1])
        for name, degraded in (("shuffled", mixed), ("time_shuffled", [c[rng.permutation(len(c))] for c in clips])):
            feats, lens = pad_clips(degraded)
            parts[name] = {"entry": ids, "lengths": lens.numpy(), "motion_emb": self.embedder.motion(feats, lens),
                           "text_emb": self.eval_text[ids]}
        if self.inbetween_rows:
            every = ~lengths_to_pad_mask(lengths, T)  # the ground truth against itself, keyed at every frame
            gt = batch_scores(Clips("inbetween", joints, joints, lengths, self.fps, reference=joints, key_mask=every))
            parts["gt"] = {"entry": ids, "lengths": lengths.numpy(), "motion_emb": self.real_emb[ids],
                           "text_emb": self.eval_text[ids], **gt}
        return parts

    @property
    def fps(self) -> float:
        """The motion's frame rate (the stages'; HumanML3D's without a model)."""
        return self.stage0.fps if self.stage0 is not None else FPS

    def _room_scores(self, world: torch.Tensor, canonical: torch.Tensor, lengths: torch.Tensor,
                     ids: Sequence[int]) -> dict[str, np.ndarray]:
        """Per-sample arrays of a Table 1 batch of the entries ``ids``: ``world`` (placed at their start poses)
        against their rooms, and ``canonical`` against the local grid (``(B, T, 22, 3)`` each)."""
        rooms = [self.real.entries[i].scene for i in ids]
        return {**batch_scores(Clips("scene_t2m", world, canonical, lengths, self.fps), [self.scenes.sdf(s) for s in rooms],
                               self.grid_spec), **self.scenes.furniture_scores(world, lengths, rooms)}

    def _placement(self, ids: np.ndarray) -> dict[str, np.ndarray]:
        """Where each clip was placed: ``scene`` (N,) names and ``start`` (N, 3) = x, z, heading; and the
        caption's clip (``text_id``, for per-family tables)."""
        ents = [self.real.entries[i] for i in ids]
        return {"scene": np.array([e.scene for e in ents]), "start": np.array([[e.x, e.z, e.heading] for e in ents]),
                "text_id": np.array([e.text_id for e in ents])}

    def scene_batch(self, chunk: np.ndarray, seed: int | Sequence[int], model=None, other_room: bool = False) -> dict[str, Any]:
        """What a Table 1 row's ``sample`` takes for the entries ``chunk``: generation text embeddings, lengths,
        the seed(s) (one per entry in an evaluation) and, for a scene ``model`` (None: Stage 0), the local grids
        in its grid spec: the entries' own, or (``other_room``) their partners' in another room
        (:func:`~sceneadapt.eval.scenes.other_room_partners`)."""
        batch = {"text": self.gen_text[chunk], "lengths": torch.from_numpy(self.real.lengths[chunk]), "seed": seed, "chunk": chunk}
        if model is not None:
            spec, grid_ids = model.grid_spec, self.partners[chunk] if other_room else chunk
            batch["grids"] = {spec: self.scenes.local_grids([self.real.entries[i] for i in grid_ids], list(grid_ids), spec)}
        return batch

    def _scene_part(self, row: Row, chunk: np.ndarray, seeds: list[int]) -> dict[str, np.ndarray]:
        """One batch of a Table 1 row: its per-sample scores (and world joints when saved) and ``seconds``."""
        ents = self.real.entries
        batch = self.scene_batch(chunk, seeds, None if row.role in (Role.STAGE0, Role.DNO) else row.model,
                                 other_room=row.role == Role.SCENE_TERM_OTHER)
        lengths = batch["lengths"]
        t0 = time.perf_counter()
        with torch.inference_mode():
            x = row.sample(batch)
        seconds = time.perf_counter() - t0
        with torch.inference_mode():
            canon = row.model.to_joints(x).cpu()
            world = place_in_scene(canon, [ents[i] for i in chunk])
        part = {"entry": chunk, "lengths": lengths.numpy(), "motion_emb": self._embed(row.model, x, lengths),
                "text_emb": self.eval_text[chunk], **self._placement(chunk),
                **self._room_scores(world, canon, lengths, chunk), "seconds": np.array(seconds)}
        if self.recipe.save_joints:
            part["world_joints"] = world.numpy()
        return part

    def _gt_batch(self, chunk: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Ground truth of ``chunk`` in the stage's feature space: normalised global root ``(B, T, 263)``."""
        from sceneadapt.motion import to_abs_root

        feats, lengths = pad_clips([self.real.features[i] for i in chunk])
        absf = torch.zeros_like(feats)
        for i, n in enumerate(lengths.tolist()):
            absf[i, :n] = to_abs_root(feats[i, :n])
        norm = (absf - self.stage0.mean.cpu()) / self.stage0.std.cpu()
        return norm.masked_fill(lengths_to_pad_mask(lengths, norm.shape[1])[..., None], 0.0), lengths

    def _embed(self, model, x: torch.Tensor, lengths: torch.Tensor) -> np.ndarray:
        return self.embedder.motion(to_relative(model.denormalize(x).cpu(), lengths), lengths)

    def inbetween_batch(self, chunk: np.ndarray, seed: int | Sequence[int]) -> dict[str, Any]:
        """What a Table 3 row's ``sample`` takes for the entries ``chunk``: their clips as the keyframes' source
        (``keyframes``, normalised global-root features ``(B, T, 263)``), ``lengths``, ``key_mask`` ``(B, T)``
        (every ``inbetween.keyframe_stride`` frames from a random phase, first and last set), the seed(s) and the
        generation text embeddings (the rows sample with null text). One seed draws the batch's phases; with one
        sampling seed per entry, each entry's phase comes from a stream derived from its seed
        (:data:`~sceneadapt.eval.shard.KEYFRAMES`), so it too is the entry's own."""
        from sceneadapt.datamodules.batch import sample_keyframe_mask

        gt, lengths = self._gt_batch(chunk)
        T, stride = gt.shape[1], self.recipe.inbetween.keyframe_stride
        if isinstance(seed, (int, np.integer)):
            key_mask = sample_keyframe_mask(lengths, T, stride, generator=torch.Generator().manual_seed(int(seed)))
        else:
            phase_seeds = S.entry_seeds(self.recipe.protocol.seed, 0, seed, S.KEYFRAMES)
            key_mask = torch.cat([sample_keyframe_mask(lengths[i:i + 1], T, stride, generator=torch.Generator().manual_seed(s))
                                  for i, s in enumerate(phase_seeds)])
        return {"text": self.gen_text[chunk], "lengths": lengths, "seed": seed, "keyframes": gt, "key_mask": key_mask}

    def _inbetween_part(self, row: Row, chunk: np.ndarray, seeds: list[int]) -> dict[str, np.ndarray]:
        """One batch of a Table 3 row: per-sample MJPE / skating scores, embeddings and ``seconds``."""
        batch = self.inbetween_batch(chunk, seeds)
        gt, lengths, key_mask = batch["keyframes"], batch["lengths"], batch["key_mask"]
        t0 = time.perf_counter()
        with torch.inference_mode():
            x = row.sample(batch)
        seconds = time.perf_counter() - t0
        with torch.inference_mode():
            pred_j, gt_j = row.model.to_joints(x).cpu(), self.stage0.to_joints(gt.to(self.device)).cpu()
        return {"entry": chunk, "lengths": lengths.numpy(), "motion_emb": self._embed(row.model, x, lengths),
                "text_emb": self.eval_text[chunk], "key_frames": key_mask.sum(1).numpy(),
                **batch_scores(Clips("inbetween", pred_j, pred_j, lengths, self.fps, reference=gt_j, key_mask=key_mask)),
                "seconds": np.array(seconds)}
