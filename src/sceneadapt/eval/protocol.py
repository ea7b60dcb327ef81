"""The pieces of an evaluation run: the evaluator's embeddings, the real clips behind the evaluation
set, the scenes, and per-sample scoring of generated motion.

Feature spaces (docs/facts.md §8.2): the stages generate *normalised global-root* features; the
evaluators expect *relative* features normalised with their own statistics. Each generated clip is
therefore de-normalised with the stage's statistics, converted with
:func:`~sceneadapt.motion.to_rel_root` over its valid frames only (its last frame extrapolates the
root velocity, as CondMDI re-extracts and duplicates it), and handed to the evaluator, which
normalises with its statistics: the ``HumanML3DDataModule`` state a ``sceneadapt fit`` checkpoint of
a :class:`ContrastiveEvaluator` carries, or ``t2m_mean/std`` for the released T2M evaluator.

Per-sample scores are plain arrays (see :func:`scene_scores`, :func:`inbetween_scores`), saved per
method row and replication, so every number in the report can be recomputed from disk.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, Sequence

import numpy as np
import torch

from sceneadapt.errors import InputError
from sceneadapt.eval.evalset import EvalEntry
from sceneadapt.motion import joints_from_features, to_rel_root

EMBED_CHUNK = 256


# --------------------------------------------------------------------------- evaluator
class Embedder(Protocol):
    """Evaluator co-embeddings: ``motion(rel_features (B, T, 263) raw, lengths (B,)) -> (B, E)`` and
    ``text(captions, tokens) -> (B, E)`` as float32 numpy arrays."""

    kind: str
    dim: int

    def motion(self, rel_features: torch.Tensor, lengths: torch.Tensor) -> np.ndarray: ...

    def text(self, captions: Sequence[str], tokens: Sequence[str]) -> np.ndarray: ...


class ContrastiveEmbedder:
    """A :class:`~sceneadapt.metrics.evaluator.ContrastiveEvaluator` checkpoint and its statistics."""

    kind = "contrastive"

    def __init__(self, model, mean: np.ndarray, std: np.ndarray):
        from sceneadapt.text import build_text_encoder

        self.model = model.eval()
        self.mean, self.std = torch.as_tensor(mean, dtype=torch.float32), torch.as_tensor(std, dtype=torch.float32)
        self.dim = int(model.hparams.embed_dim)
        self.text_encoder_name = str(model.hparams.text_encoder)
        self._text_encoder = build_text_encoder(self.text_encoder_name)

    @torch.inference_mode()
    def motion(self, rel_features: torch.Tensor, lengths: torch.Tensor) -> np.ndarray:
        x = (rel_features.float() - self.mean) / self.std
        pad = torch.arange(x.shape[1])[None, :] >= lengths[:, None]
        x = x.masked_fill(pad[..., None], 0.0)
        out = [self.model.embed_motion(x[i:i + EMBED_CHUNK], pad[i:i + EMBED_CHUNK]) for i in range(0, len(x), EMBED_CHUNK)]
        return torch.cat(out).numpy().astype(np.float32)

    @torch.inference_mode()
    def text(self, captions: Sequence[str], tokens: Sequence[str]) -> np.ndarray:
        emb = self._text_encoder.encode(list(captions)).float()
        return self.model.embed_text(emb).numpy().astype(np.float32)


class T2MEmbedder:
    """The released T2M evaluator (a folder, layout in :mod:`sceneadapt.metrics.evaluator.t2m`)."""

    kind = "t2m"

    def __init__(self, model):
        self.model, self.dim = model.eval(), 512

    @torch.inference_mode()
    def motion(self, rel_features: torch.Tensor, lengths: torch.Tensor) -> np.ndarray:
        return self.model.embed_motion(rel_features.float(), lengths).numpy().astype(np.float32)

    @torch.inference_mode()
    def text(self, captions: Sequence[str], tokens: Sequence[str]) -> np.ndarray:
        return self.model.embed_text(list(tokens)).numpy().astype(np.float32)


def _datamodule_stats(ckpt: dict, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """The relative-feature statistics a ``sceneadapt fit`` evaluator checkpoint carries."""
    for value in ckpt.values():
        if isinstance(value, dict) and isinstance(value.get("normalizer"), dict):
            if value.get("abs_root", False):
                raise InputError(path, "the evaluator was trained on global-root features (abs_root: true); "
                                       "evaluators take relative features (train it with abs_root: false)")
            norm = value["normalizer"]
            return np.asarray(norm["mean"], np.float32), np.asarray(norm["std"], np.float32)
    raise InputError(path, "holds no DataModule normalisation statistics (train it with `sceneadapt fit -c "
                           "recipes/evaluator.yaml` on a HumanML3DDataModule)")


def load_embedder(kind: str, path: str | Path) -> Embedder:
    """Load the evaluator named by a recipe; a file of the wrong kind raises :class:`InputError`."""
    path = Path(path)
    if kind == "t2m":
        from sceneadapt.metrics.evaluator import T2MEvaluator

        return T2MEmbedder(T2MEvaluator.from_checkpoint(path))
    from sceneadapt.metrics.evaluator import ContrastiveEvaluator
    from sceneadapt.stages.checkpoint import read_checkpoint

    ckpt = read_checkpoint(path)
    if ckpt.get("sceneadapt_class"):
        raise InputError(path, f"checkpoint holds a {ckpt['sceneadapt_class']}, expected a ContrastiveEvaluator")
    hp = {k: v for k, v in ckpt["hyper_parameters"].items() if not k.startswith("_")}
    class_path = str(ckpt["hyper_parameters"].get("_class_path", "ContrastiveEvaluator"))
    if not class_path.endswith("ContrastiveEvaluator"):
        raise InputError(path, f"checkpoint holds a {class_path}, expected a ContrastiveEvaluator")
    try:
        model = ContrastiveEvaluator(**hp)
        model.load_state_dict(ckpt["state_dict"], strict=True)
    except (TypeError, RuntimeError) as e:
        raise InputError(path, f"not a ContrastiveEvaluator checkpoint ({str(e).splitlines()[0][:160]})") from None
    mean, std = _datamodule_stats(ckpt, path)
    return ContrastiveEmbedder(model, mean, std)


# --------------------------------------------------------------------------- real clips
@dataclass
class RealClips:
    """Ground-truth motion of the evaluation-set entries (raw relative features, first
    ``max_frames`` frames of each caption's segment) and of random training clips."""

    entries: list[EvalEntry]
    features: list[np.ndarray]  # (L_i, 263) float32
    lengths: np.ndarray  # (N,) int64
    train_features: list[np.ndarray]
    dropped: int  # entries whose clip the HumanML3D index filtered out


def entry_sample_name(e: EvalEntry) -> str:
    """The HumanML3D index's sample name of an entry: the clip id, or ``id@line`` for a sub-segment."""
    return e.text_id if (e.t_start == 0.0 and e.t_end == 0.0) else f"{e.text_id}@{e.caption_index + 1}"


def load_real_clips(humanml3d: str | Path, entries: list[EvalEntry], split: str, max_frames: int,
                    max_train: int) -> RealClips:
    """Look every entry's segment up in the ``split`` index; also up to ``max_train`` training clips."""
    from sceneadapt.datamodules.humanml3d import HumanML3DDataModule

    dm = HumanML3DDataModule(str(humanml3d), abs_root=False, text_encoder="hash")

    def window(index, i: int) -> np.ndarray:
        row = int(index.clip_offsets[index.clip[i]] + index.start[i])
        n = min(int(index.end[i] - index.start[i]), max_frames)
        return np.array(index.features[row:row + n], dtype=np.float32)

    index = dm.index(split)
    by_name = {str(n): i for i, n in enumerate(index.names)}
    kept, feats = [], []
    for e in entries:
        i = by_name.get(entry_sample_name(e))
        if i is not None:
            kept.append(e)
            feats.append(window(index, i))
    if len(kept) < 32:
        raise InputError(Path(humanml3d) / f"{split}.txt", f"only {len(kept)} evaluation-set entries have a usable "
                         "clip; R-precision needs at least 32")
    train = dm.index("train")
    pick = np.random.default_rng(0).permutation(len(train))[:max_train]
    return RealClips(kept, feats, np.array([len(f) for f in feats], np.int64), [window(train, int(i)) for i in pick],
                     len(entries) - len(kept))


def pad_clips(clips: Sequence[np.ndarray]) -> tuple[torch.Tensor, torch.Tensor]:
    """(L_i, 263) arrays -> zero-padded ``(B, T, 263)`` float32 and ``(B,)`` lengths."""
    lengths = torch.tensor([len(c) for c in clips], dtype=torch.long)
    out = torch.zeros(len(clips), int(lengths.max()), clips[0].shape[-1])
    for i, c in enumerate(clips):
        out[i, : len(c)] = torch.from_numpy(np.asarray(c, np.float32))
    return out, lengths


def to_relative(features_abs: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
    """De-normalised global-root ``(B, T, 263)`` -> relative features, each clip over its valid frames.

    One batched :func:`~sceneadapt.motion.to_rel_root` (frame t's root velocities read frame t + 1);
    then each clip's last valid frame, which read a padded frame, takes the frame before's root
    velocities, the constant-velocity extrapolation ``to_rel_root`` gives a clip of its own length
    (0 for a one-frame clip). Frames past each length are zero.
    """
    out = to_rel_root(features_abs)
    B, T = out.shape[:2]
    last = (lengths - 1).clamp(min=0)
    rows = torch.arange(B)
    before = out[rows, (lengths - 2).clamp(min=0), :3]
    out[rows, last, :3] = torch.where((lengths >= 2)[:, None], before, torch.zeros_like(before))
    return out.masked_fill(~valid_mask(lengths, T)[..., None], 0.0)


# --------------------------------------------------------------------------- scenes
class Scenes:
    """SDF grids (one per scene, cached by the release) and local occupancy grids per entry, on ``device``: the
    SDF queries of the scores and the local grids run where the evaluation samples (a CUDA GPU or the CPU)."""

    def __init__(self, trumans: str | Path, device: str | torch.device = "cpu"):
        from sceneadapt.datamodules.trumans_release import TrumansRelease

        self.device = torch.device(device)
        self._on_device: dict[str, Any] = {}
        self.release = TrumansRelease.open(trumans)
        self._local: dict[tuple, torch.Tensor] = {}
        self._walls: dict[str, Any] = {}
        self._layouts: dict | None = None

    def on(self, device: str | torch.device) -> "Scenes":
        """The same release and layouts with grids on ``device`` (caches of its own)."""
        other = copy.copy(self)
        other.device, other._on_device, other._local, other._walls = torch.device(device), {}, {}, {}
        return other

    def layout(self, scene: str):
        """The room's furniture layout (:class:`~sceneadapt.datamodules.synthetic.layout.RoomLayout`) from the
        embedded world's ``room_layout.json``, or None (a real TRUMANS release has no such file)."""
        from sceneadapt.datamodules.synthetic.layout import load_room_layout

        if self._layouts is None:
            self._layouts = load_room_layout(self.release.root) or {}
        return self._layouts.get(scene)

    def walls_only_sdf(self, scene: str):
        """The room's SDF with every furniture piece removed (its walls alone), or None without a layout."""
        from sceneadapt.datamodules.synthetic.layout import walls_only
        from sceneadapt.scene import OccupancyGrid, SDFGrid

        room = self.layout(scene)
        if room is None:
            return None
        if scene not in self._walls:
            g = self.release.occupancy(scene)
            bare = OccupancyGrid(walls_only(g.occupancy, g.origin, float(g.spacing[0]), room), g.origin, g.spacing)
            self._walls[scene] = SDFGrid.from_occupancy(bare, self.release.outside).to(self.device)
        return self._walls[scene]

    def furniture_scores(self, world_joints: torch.Tensor, lengths: torch.Tensor, scenes: Sequence[str]) -> dict[str, np.ndarray]:
        """``furniture_frames (B,)``: valid frames with a joint deeper than δ inside geometry that lies at a
        furniture piece of the room's layout (the rest of the colliding frames touch only walls); empty
        without a layout (a real release)."""
        from sceneadapt.datamodules.synthetic.layout import near_furniture
        from sceneadapt.scene.sdf import COLLISION_DELTA

        rooms = [self.layout(s) for s in scenes]
        if any(r is None for r in rooms):
            return {}
        valid = valid_mask(lengths, world_joints.shape[1]).numpy()
        out = np.zeros(len(scenes), dtype=np.int64)
        for i, (scene, room) in enumerate(zip(scenes, rooms)):
            j = world_joints[i].double()
            d = self.sdf(scene).query(j.to(self.sdf(scene).device)).cpu().numpy()  # (T, J)
            hit = (d < -COLLISION_DELTA) & near_furniture(room, j.numpy().reshape(-1, 3)).reshape(d.shape)
            out[i] = int((hit.any(-1) & valid[i]).sum())
        return {"furniture_frames": out}

    def sdf(self, scene: str):
        if scene not in self.release.scene_list:
            raise InputError(self.release.root, f"the evaluation set names scene {scene!r}, not in scene_list.npy")
        if self.device.type == "cpu":
            return self.release.sdf(scene)
        if scene not in self._on_device:
            self._on_device[scene] = self.release.sdf(scene).to(self.device)
        return self._on_device[scene]

    def local_grids(self, entries: Sequence[EvalEntry], ids: Sequence[int], spec=None) -> torch.Tensor:
        """``(B, 1, *spec.shape)`` canonical local occupancy at each entry's start pose, built with ``spec``
        (:class:`~sceneadapt.scene.LocalGridSpec`, default the default grid); cached by (spec, id)."""
        from sceneadapt.scene import LocalGridSpec

        spec = LocalGridSpec() if spec is None else spec
        todo = [(k, e) for k, e in zip(ids, entries) if (spec, k) not in self._local]
        for scene in sorted({e.scene for _, e in todo}):
            group = [(k, e) for k, e in todo if e.scene == scene]
            origin = torch.tensor([[e.x, e.z] for _, e in group], dtype=torch.float64)
            heading = torch.tensor([e.heading for _, e in group], dtype=torch.float64)
            grids = spec.grid(self.sdf(scene), origin, heading)
            for (k, _), g in zip(group, grids):
                self._local[(spec, k)] = g
        return torch.stack([self._local[(spec, k)] for k in ids])[:, None]


def other_room_partners(entries: Sequence[EvalEntry]) -> np.ndarray:
    """For each entry, the index of the next entry (in evaluation-set order, cyclic) in another room, or −1
    when every entry is in the same room: whose local grid the ``D(∅,S′)`` control row is given.

    Under a room split the entries are all in test rooms (:mod:`sceneadapt.eval.evalset`), so the partner
    is another held-out room; that needs at least 2 test rooms among the entries, which the room hash
    guarantees from 10 rooms on (:func:`~sceneadapt.datamodules.trumans_split.room_hash_split`). With one
    the row is left out with a note, as for a one-room world.

    >>> from types import SimpleNamespace as E
    >>> other_room_partners([E(scene="a"), E(scene="a"), E(scene="b"), E(scene="a")]).tolist()
    [2, 2, 3, 2]
    """
    rooms = [e.scene for e in entries]
    n = len(rooms)
    return np.array([next(((k + d) % n for d in range(1, n) if rooms[(k + d) % n] != rooms[k]), -1)
                     for k in range(n)], dtype=np.int64)


def place_in_scene(joints: torch.Tensor, entries: Sequence[EvalEntry]) -> torch.Tensor:
    """Canonical joints ``(B, T, 22, 3)`` -> world frame at each entry's start pose."""
    from sceneadapt.scene import to_world

    origin = torch.tensor([[e.x, e.z] for e in entries], dtype=torch.float64)
    heading = torch.tensor([e.heading for e in entries], dtype=torch.float64)
    return to_world(joints.double(), origin, heading).float()


# --------------------------------------------------------------------------- per-sample scores
def valid_mask(lengths: torch.Tensor, T: int) -> torch.Tensor:
    return torch.arange(T)[None, :] < lengths[:, None]


def scene_scores(world_joints: torch.Tensor, lengths: torch.Tensor, sdfs: Sequence[Any]) -> dict[str, np.ndarray]:
    """Per-clip collision sums (paper "Evaluation Metrics", δ = 2 cm) from one SDF pass.

    Returns ``valid_frames``, ``colliding_frames``, ``depth_sum`` (Σ per-frame max depth over
    colliding frames), ``joint_fraction_sum`` (Σ colliding-joint fraction over colliding frames),
    each ``(B,)``, and the per-frame max depths of all colliding frames, ``colliding_depth (M,)``,
    clip ``i``'s at ``colliding_offsets[i]:colliding_offsets[i + 1]``.
    """
    from sceneadapt.metrics.scene import frame_collisions

    fc = frame_collisions(world_joints, list(sdfs), valid_mask(lengths, world_joints.shape[1]))
    depth = torch.where(fc.colliding, fc.max_depth, 0.0)
    counts = fc.colliding.sum(1)
    return {
        "valid_frames": fc.valid.sum(1).numpy().astype(np.int64),
        "colliding_frames": counts.numpy().astype(np.int64),
        "depth_sum": depth.sum(1).numpy().astype(np.float64),
        "joint_fraction_sum": torch.where(fc.colliding, fc.joint_fraction, 0.0).sum(1).numpy().astype(np.float64),
        "colliding_depth": fc.max_depth[fc.colliding].numpy().astype(np.float64),
        "colliding_offsets": np.concatenate([[0], np.cumsum(counts.numpy())]).astype(np.int64),
    }


def concat_records(parts: list[dict]) -> dict[str, np.ndarray]:
    """Per-batch score dicts -> one record: arrays concatenated, ``colliding_offsets`` rebuilt."""
    rec = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k != "colliding_offsets"}
    if "colliding_frames" in rec:
        rec["colliding_offsets"] = np.concatenate([[0], np.cumsum(rec["colliding_frames"])]).astype(np.int64)
    return rec


def coverage_scores(canonical_joints: torch.Tensor, lengths: torch.Tensor, spec) -> dict[str, np.ndarray]:
    """``inside_frames (B,)``: valid frames whose pelvis lies inside the local grid ``spec`` (canonical
    frame); ``grid_coverage`` is their share of the valid frames (:func:`~sceneadapt.eval.scores.scene_metrics`).
    ``start_offset (B,)``: the first frame's pelvis distance in x, z (m) from the canonical start, which
    the clip is placed at (the entry's start pose: the paper's first-frame position)."""
    inside = spec.covers(canonical_joints[:, :, 0].double()) & valid_mask(lengths, canonical_joints.shape[1])
    start = canonical_joints[:, 0, 0][:, [0, 2]].double().norm(dim=-1)
    return {"inside_frames": inside.sum(1).numpy().astype(np.int64), "start_offset": start.numpy()}


def inbetween_scores(pred_joints: torch.Tensor, gt_joints: torch.Tensor, key_mask: torch.Tensor,
                     lengths: torch.Tensor, fps: float) -> dict[str, np.ndarray]:
    """Per-clip MJPE at keyframes / over valid frames (m) and the two skating ratios (docs/facts.md §3.3, §6).

    ``mjpe_key_local`` / ``mjpe_all_local`` are the same MJPEs of root-relative joints (every frame's pelvis
    moved to the origin): next to ``mjpe_key`` / ``mjpe_all`` they tell the root's path from the pose."""
    from sceneadapt.metrics.functional import foot_skating, keyframe_mjpe, skating_ratio

    valid = valid_mask(lengths, pred_joints.shape[1])
    key_err, has_key, all_err, _ = keyframe_mjpe(pred_joints, gt_joints, key_mask & valid, valid)
    local_key, _, local_all, _ = keyframe_mjpe(pred_joints - pred_joints[:, :, :1], gt_joints - gt_joints[:, :, :1],
                                               key_mask & valid, valid)
    return {
        "mjpe_key": np.asarray(key_err, np.float64), "has_key": np.asarray(has_key, bool),
        "mjpe_key_local": np.asarray(local_key, np.float64),
        "mjpe_all": np.asarray(all_err, np.float64), "mjpe_all_local": np.asarray(local_all, np.float64),
        "foot_skating": np.asarray(foot_skating(pred_joints, valid, fps=fps), np.float64),
        "skating_ratio": np.asarray(skating_ratio(pred_joints, valid, fps=fps), np.float64),
    }


def rel_joints(rel_features: torch.Tensor) -> torch.Tensor:
    """Raw relative features ``(B, T, 263)`` -> canonical joints (frame-0 root at the origin)."""
    return joints_from_features(rel_features, abs_root=False)
