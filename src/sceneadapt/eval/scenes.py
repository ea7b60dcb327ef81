"""The evaluation's scenes: each room's SDF (the collision scores query it) and the local occupancy grids the
scene rows sample with, on the device the evaluation runs on; and where each clip is placed in its room."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from sceneadapt.datamodules.batch import lengths_to_pad_mask
from sceneadapt.errors import InputError
from sceneadapt.eval.evalset import EvalEntry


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
        valid = (~lengths_to_pad_mask(lengths, world_joints.shape[1])).numpy()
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
