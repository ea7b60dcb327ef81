"""Can the embedded world measure scene-awareness? Real motion at the evaluation start poses, per family,
and how much of the motion the local scene grid holds (docs/scene.md).

    .venv/bin/python benchmarks/bench_world.py [--world data/world] [--num 256] [--windows 120 196]

Prints the rooms (shapes, furniture, free-standing pieces) and how much the scene corpus asks of the
room: the share of walks whose straight start->goal line is blocked (passes within the body radius of
geometry) and of Stage 2 training clips whose straight root interpolation between consecutive keyframes
(every 40 frames and the first and last, as ``sample_keyframe_mask`` draws them) is blocked or passes
through geometry. Then, for each clip window: real-motion CFR / MMP / JCR over the evaluation set, the
share of its colliding frames that touch furniture rather than only walls (``trumans/room_layout.json``),
its grid coverage; CFR per action family (the world's ``humanml3d/clips.csv``: locomotion should be high,
in-place near 0); and the grid coverage of the Stage 2 training clips (TRUMANS train split).
No training and no timing: every number comes from the same functions ``sceneadapt evaluate`` uses.
Goals for the embedded world: blocked straight lines >= 50% of walks; real-motion CFR in [0.25, 0.40];
furniture in >= a third of the colliding frames.
"""

from __future__ import annotations

import argparse
import collections
import csv
import tempfile
from pathlib import Path

import numpy as np
import torch

from sceneadapt.datamodules import TrumansDataModule
from sceneadapt.datamodules.batch import sample_keyframe_mask
from sceneadapt.datamodules.synthetic.layout import BODY_RADIUS, line_blocked, load_room_layout, near_furniture, walk_segments
from sceneadapt.datamodules.synthetic.paths import ClearanceMap
from sceneadapt.eval.data import load_real_clips, rel_joints
from sceneadapt.eval.per_sample import coverage_scores, scene_scores
from sceneadapt.eval.scenes import Scenes, place_in_scene
from sceneadapt.eval.evalset import build_evalset, load_evalset, write_evalset
from sceneadapt.motion import joints_from_features
from sceneadapt.scene import LocalGridSpec, OccupancyGrid, to_world

KEYFRAME_STRIDE = 40
THROUGH = 0.02  # m: a root point this close to an occupied column is inside geometry (one voxel)


def clearance_maps(trumans: Path, names) -> dict[str, ClearanceMap]:
    out = {}
    for name in names:
        g = OccupancyGrid.load(trumans / "Scene" / f"{name}.npy")
        out[str(name)] = ClearanceMap.from_occupancy(g.occupancy, (g.origin[0], g.origin[2]), float(g.spacing[0]))
    return out


def corpus_stats(trumans: Path, cmaps: dict[str, ClearanceMap]) -> dict:
    """Rooms, furniture and the walks of the written sequences (30 fps) with a blocked straight line."""
    joints, seg = np.load(trumans / "human_joints.npy", mmap_mode="r"), np.load(trumans / "seg_name.npy")
    flag, names = np.load(trumans / "scene_flag.npy"), np.load(trumans / "scene_list.npy")
    walks = blocked = 0
    bounds = np.flatnonzero(np.r_[True, seg[1:] != seg[:-1], True])
    for a, b in zip(bounds[:-1], bounds[1:]):
        root = np.asarray(joints[a:b, 0][:, [0, 2]], dtype=np.float64)
        cmap = cmaps[str(names[flag[a]])]
        for s, e in walk_segments(root):
            walks += 1
            blocked += line_blocked(cmap, root[s], root[e], BODY_RADIUS)
    layout = load_room_layout(trumans) or {}
    pieces = [f for room in layout.values() for f in room.furniture]
    shapes = collections.Counter(room.shape for room in layout.values())
    return {"rooms": len(names), "shapes": dict(shapes), "furniture": len(pieces),
            "free_standing": sum(f.free_standing for f in pieces), "walks": walks,
            "blocked": blocked / max(walks, 1), "has_layout": bool(layout)}


def keyframe_blocking(ds, dm, cmaps: dict[str, ClearanceMap], seed: int = 0) -> tuple[float, float]:
    """Shares of clips whose straight root x/z interpolation between consecutive keyframes comes within the
    body radius of geometry, and passes through it (root clearance < ``THROUGH``)."""
    gen = torch.Generator().manual_seed(seed)
    near = through = 0
    for i in range(len(ds)):
        item = ds[i]
        canon = joints_from_features(dm.normalizer.denormalize(item["motion"]), abs_root=True).double()
        root = to_world(canon, item["start_xz"].double(), item["start_heading"].double())[:, 0].numpy()[:, [0, 2]]
        keys = np.flatnonzero(sample_keyframe_mask(torch.tensor([len(root)]), len(root), KEYFRAME_STRIDE, gen)[0].numpy())
        cmap = cmaps[item["scene_name"]]
        near += any(line_blocked(cmap, root[a], root[b], BODY_RADIUS) for a, b in zip(keys[:-1], keys[1:]))
        through += any(line_blocked(cmap, root[a], root[b], THROUGH) for a, b in zip(keys[:-1], keys[1:]))
    return near / max(len(ds), 1), through / max(len(ds), 1)


def furniture_frames(world_joints: torch.Tensor, sdf, room) -> int:
    """Colliding frames (any joint deeper than δ = 2 cm) of one clip (T, 22, 3) with a colliding joint at a
    furniture piece of ``room`` (a :class:`RoomLayout`)."""
    d = sdf.query(world_joints.float())  # (T, 22)
    hit = d < -0.02
    at = torch.from_numpy(near_furniture(room, world_joints.reshape(-1, 3).numpy()).reshape(hit.shape))
    return int((hit & at).any(-1).sum())


def real_motion(world: Path, entries, window: int, spec: LocalGridSpec) -> tuple[dict, dict]:
    fam = {r["id"]: r["family"] for r in csv.DictReader(open(world / "humanml3d" / "clips.csv"))}
    real = load_real_clips(world / "humanml3d", entries, "test", window, 32)
    scenes = Scenes(world / "trumans")
    layout = load_room_layout(world / "trumans")
    per = collections.defaultdict(lambda: np.zeros(3))  # colliding frames, valid frames, clips
    tot = collections.Counter()
    for e, f in zip(real.entries, real.features):
        joints = rel_joints(torch.from_numpy(f))[None]
        lengths = torch.tensor([len(f)])
        placed = place_in_scene(joints, [e])
        sc = scene_scores(placed, lengths, [scenes.sdf(e.scene)])
        cov = coverage_scores(joints, lengths, spec)
        if layout is not None:
            tot.update(furn=furniture_frames(placed[0], scenes.sdf(e.scene), layout[e.scene]))
        per[fam[e.text_id]] += [sc["colliding_frames"][0], sc["valid_frames"][0], 1]
        tot.update(coll=int(sc["colliding_frames"][0]), valid=int(sc["valid_frames"][0]), inside=int(cov["inside_frames"][0]),
                   depth=float(sc["depth_sum"][0]), joints=float(sc["joint_fraction_sum"][0]))
    summary = {"clips": len(real.entries), "cfr": tot["coll"] / tot["valid"], "mmp": tot["depth"] / max(tot["coll"], 1),
               "jcr": tot["joints"] / max(tot["coll"], 1), "coverage": tot["inside"] / tot["valid"],
               "furniture": tot["furn"] / max(tot["coll"], 1) if layout is not None else float("nan")}
    return summary, per


def training_coverage(world: Path, window: int, spec: LocalGridSpec, cache: str,
                      cmaps: dict[str, ClearanceMap]) -> tuple[int, float, tuple[float, float]]:
    dm = TrumansDataModule(str(world / "trumans"), clip_frames=window, max_frames=window, cache_dir=cache,
                           grid_extent=spec.flat_extent())
    ds = dm.dataset("train")
    blocking = keyframe_blocking(ds, dm, cmaps)
    inside = valid = 0
    for i in range(len(ds)):
        canon = joints_from_features(dm.normalizer.denormalize(ds[i]["motion"]), abs_root=True)
        inside += int(spec.covers(canon[:, 0].double()).sum())
        valid += len(canon)
    return len(ds), inside / max(valid, 1), blocking


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default="data/world")
    ap.add_argument("--num", type=int, default=256)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--windows", type=int, nargs="+", default=[120, 196])
    args = ap.parse_args()
    world, spec = Path(args.world), LocalGridSpec()
    cmaps = clearance_maps(world / "trumans", np.load(world / "trumans" / "scene_list.npy"))
    c = corpus_stats(world / "trumans", cmaps)
    print(f"rooms: {c['rooms']} {c['shapes'] or '(no room_layout.json)'}; furniture {c['furniture']}, "
          f"free-standing {c['free_standing']}; walks {c['walks']}, straight line blocked "
          f"(within {BODY_RADIUS} m of geometry) in {c['blocked']:.3f}\n")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "evalset.json"
        es = build_evalset(world / "humanml3d", world / "trumans", num=args.num, seed=args.seed, split="test")
        write_evalset(path, es)
        entries = load_evalset(path)
        s = es["summary"]
        print(f"evaluation set: {s['entries']} entries, start-pose clearance {s['clearance_min_m']:.2f}-"
              f"{s['clearance_max_m']:.2f} m; local grid {spec.to_dict()}\n")
        print("| window (frames) | clips | real-motion CFR | colliding frames at furniture | MMP (m) | JCR | "
              "grid coverage, evaluation clips | Stage 2 training clips | their grid coverage | "
              f"keyframe interpolation (every {KEYFRAME_STRIDE}) blocked | through geometry |")
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        families = {}
        for w in args.windows:
            summary, per = real_motion(world, entries, w, spec)
            n_train, cov_train, (near, through) = training_coverage(world, w, spec, tmp, cmaps)
            families[w] = per
            print(f"| {w} | {summary['clips']} | {summary['cfr']:.3f} | {summary['furniture']:.3f} | {summary['mmp']:.3f} | "
                  f"{summary['jcr']:.3f} | {summary['coverage']:.3f} | {n_train} | {cov_train:.3f} | {near:.3f} | "
                  f"{through:.3f} |")
        w = args.windows[-1]
        names = sorted(families[w], key=lambda k: -families[w][k][0] / families[w][k][1])
        print(f"\n| family | clips | CFR, {' | CFR, '.join(f'{x} frames' for x in args.windows)} |")
        print("|---|---|" + "---|" * len(args.windows))
        for k in names:
            cells = " | ".join(f"{families[x][k][0] / families[x][k][1]:.3f}" if k in families[x] else "–" for x in args.windows)
            print(f"| {k} | {int(families[w][k][2])} | {cells} |")


if __name__ == "__main__":
    main()
