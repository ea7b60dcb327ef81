"""Can the embedded world measure scene-awareness? Real motion at the evaluation start poses, per family,
and how much of the motion the local scene grid holds (docs/scene.md).

    .venv/bin/python benchmarks/bench_world.py [--world data/world] [--num 256] [--windows 120 196]

Prints, for each clip window: real-motion CFR / MMP / JCR over the evaluation set and its grid coverage;
CFR per action family (the world's ``humanml3d/clips.csv``: locomotion should be high, in-place near 0);
and the grid coverage of the Stage 2 training clips (TRUMANS train split, the DataModule's clips).
No training and no timing: every number comes from the same functions ``sceneadapt evaluate`` uses.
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
from sceneadapt.eval import protocol as P
from sceneadapt.eval.evalset import build_evalset, load_evalset, write_evalset
from sceneadapt.motion import joints_from_features
from sceneadapt.scene import LocalGridSpec


def real_motion(world: Path, entries, window: int, spec: LocalGridSpec) -> tuple[dict, dict]:
    fam = {r["id"]: r["family"] for r in csv.DictReader(open(world / "humanml3d" / "clips.csv"))}
    real = P.load_real_clips(world / "humanml3d", entries, "test", window, 32)
    scenes = P.Scenes(world / "trumans")
    per = collections.defaultdict(lambda: np.zeros(3))  # colliding frames, valid frames, clips
    tot = collections.Counter()
    for e, f in zip(real.entries, real.features):
        joints = P.rel_joints(torch.from_numpy(f))[None]
        lengths = torch.tensor([len(f)])
        sc = P.scene_scores(P.place_in_scene(joints, [e]), lengths, [scenes.sdf(e.scene)])
        cov = P.coverage_scores(joints, lengths, spec)
        per[fam[e.text_id]] += [sc["colliding_frames"][0], sc["valid_frames"][0], 1]
        tot.update(coll=int(sc["colliding_frames"][0]), valid=int(sc["valid_frames"][0]), inside=int(cov["inside_frames"][0]),
                   depth=float(sc["depth_sum"][0]), joints=float(sc["joint_fraction_sum"][0]))
    summary = {"clips": len(real.entries), "cfr": tot["coll"] / tot["valid"], "mmp": tot["depth"] / max(tot["coll"], 1),
               "jcr": tot["joints"] / max(tot["coll"], 1), "coverage": tot["inside"] / tot["valid"]}
    return summary, per


def training_coverage(world: Path, window: int, spec: LocalGridSpec, cache: str) -> tuple[int, float]:
    dm = TrumansDataModule(str(world / "trumans"), clip_frames=window, max_frames=window, cache_dir=cache,
                           grid_extent=spec.flat_extent())
    ds = dm.dataset("train")
    inside = valid = 0
    for i in range(len(ds)):
        canon = joints_from_features(dm.normalizer.denormalize(ds[i]["motion"]), abs_root=True)
        inside += int(spec.covers(canon[:, 0].double()).sum())
        valid += len(canon)
    return len(ds), inside / max(valid, 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default="data/world")
    ap.add_argument("--num", type=int, default=256)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--windows", type=int, nargs="+", default=[120, 196])
    args = ap.parse_args()
    world, spec = Path(args.world), LocalGridSpec()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "evalset.json"
        es = build_evalset(world / "humanml3d", world / "trumans", num=args.num, seed=args.seed, split="test")
        write_evalset(path, es)
        entries = load_evalset(path)
        s = es["summary"]
        print(f"evaluation set: {s['entries']} entries, start-pose clearance {s['clearance_min_m']:.2f}-"
              f"{s['clearance_max_m']:.2f} m; local grid {spec.to_dict()}\n")
        print("| window (frames) | clips | real-motion CFR | MMP (m) | JCR | grid coverage, evaluation clips | "
              "Stage 2 training clips | their grid coverage |")
        print("|---|---|---|---|---|---|---|---|")
        families = {}
        for w in args.windows:
            summary, per = real_motion(world, entries, w, spec)
            n_train, cov_train = training_coverage(world, w, spec, tmp)
            families[w] = per
            print(f"| {w} | {summary['clips']} | {summary['cfr']:.3f} | {summary['mmp']:.3f} | {summary['jcr']:.3f} | "
                  f"{summary['coverage']:.3f} | {n_train} | {cov_train:.3f} |")
        w = args.windows[-1]
        names = sorted(families[w], key=lambda k: -families[w][k][0] / families[w][k][1])
        print(f"\n| family | clips | CFR, {' | CFR, '.join(f'{x} frames' for x in args.windows)} |")
        print("|---|---|" + "---|" * len(args.windows))
        for k in names:
            cells = " | ".join(f"{families[x][k][0] / families[x][k][1]:.3f}" if k in families[x] else "–" for x in args.windows)
            print(f"| {k} | {int(families[w][k][2])} | {cells} |")


if __name__ == "__main__":
    main()
