"""The observer checks (sceneadapt.eval.families) on ground-truth motion of the embedded world:
each family's check must fire on that family's clips and stay quiet on clearly different ones."""

import csv
from collections import defaultdict

import numpy as np

from sceneadapt.eval.families import CHECKS, judge

OWN = {"walk": ["walk", "jog", "run"], "turn": ["turn_left", "turn_right", "spin"], "jump": ["jump_in_place", "hop"],
       "wave": ["wave"], "circle": ["circle"]}
OTHER = {"walk": ["stand", "wave", "squat", "jump_in_place"], "turn": ["walk", "stand", "wave"],
         "jump": ["walk", "stand", "wave", "squat"], "wave": ["squat", "kick", "punch"], "circle": ["walk", "stand", "zigzag"]}


def test_family_checks_on_ground_truth(tiny_world):
    root = tiny_world / "humanml3d"
    clips = defaultdict(list)
    for row in csv.DictReader(open(root / "clips.csv")):
        clips[row["family"]].append(np.load(root / "new_joints" / f"{row['id']}.npy"))
    for fam in CHECKS:
        own = [judge(fam, j) for f in OWN[fam] for j in clips.get(f, [])]
        other = [judge(fam, j) for f in OTHER[fam] for j in clips.get(f, [])]
        if own:
            assert np.mean(own) >= 0.75, (fam, own)
        if other:
            assert np.mean(other) <= 0.25, (fam, other)
