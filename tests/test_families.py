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


class _RecordingModel:
    """A stage-module stand-in for judge_model: records how it is asked to sample, returns still joints."""

    fps, max_frames, guidance, guidance_interval = 20.0, 120, 1.7, (0.0, 100.0)

    def __init__(self):
        self.calls = []

    def encode_text(self, texts):
        import torch

        return torch.zeros(len(texts), 4)

    def sample(self, conditions, lengths, sampling):
        import torch

        self.calls.append({"guidance": sampling.w_t, "guidance_interval": sampling.guidance_interval})
        return torch.zeros(len(conditions.text_emb), lengths[0], 263)

    def to_joints(self, x):
        import torch

        return torch.zeros(*x.shape[:2], 22, 3)


def test_judge_model_samples_at_the_models_recipe_settings_unless_told():
    from sceneadapt.eval.families import judge_model

    model = _RecordingModel()
    rates = judge_model(model, n=2)
    assert set(rates) == set(CHECKS) and all(r == 0.0 for r in rates.values())  # still joints: no family's signature
    assert {(c["guidance"], c["guidance_interval"]) for c in model.calls} == {(1.7, (0.0, 100.0))}
    model.calls.clear()
    judge_model(model, n=2, guidance=2.5, guidance_interval=None)
    assert {(c["guidance"], c["guidance_interval"]) for c in model.calls} == {(2.5, None)}
