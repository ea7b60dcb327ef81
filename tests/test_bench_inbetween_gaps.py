"""benchmarks/bench_inbetween_gaps.py: the distance of a frame to its nearest keyframe, and the error table by
that distance, sampled through the evaluation's own Table 3 rows."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch
from evaluate_fixtures import build_models, write_recipe

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import bench_inbetween_gaps as G  # noqa: E402


def test_keyframe_distance_counts_frames_to_the_nearest_keyframe_of_each_clip():
    key = torch.zeros(2, 9, dtype=torch.bool)
    key[0, [0, 8]] = True
    key[1, 3] = True
    assert G.keyframe_distance(key).tolist() == [[0, 1, 2, 3, 4, 3, 2, 1, 0], [3, 2, 1, 0, 1, 2, 3, 4, 5]]
    assert (G.keyframe_distance(torch.zeros(1, 4, dtype=torch.bool)) >= 4).all()  # no keyframe: beyond every bucket


def test_frame_errors_split_a_root_shift_from_a_pose_change():
    gt = torch.randn(1, 3, 22, 3, generator=torch.Generator().manual_seed(0))
    shifted = gt + torch.tensor([0.3, 0.0, 0.4])
    err = G.frame_errors(shifted, gt)
    torch.testing.assert_close(err["root"], torch.full((1, 3), 0.5))
    torch.testing.assert_close(err["global"], torch.full((1, 3), 0.5))
    assert float(err["pose"].abs().max()) < 1e-6


@pytest.mark.slow
def test_gap_table_on_tiny_models(tiny_world, tmp_path):
    files = build_models(tiny_world, tmp_path / "models")
    recipe = write_recipe(tmp_path / "eval.yaml", tiny_world, files, tmp_path / "unused", tmp_path / "evalset.json",
                          protocol={"replications": 1, "num_samples": 32, "seed": 0}, scene={"sceneadapt": str(files["stage2"])},
                          inbetween={"keyframe_stride": 20, "imputation": True, "lora": str(files["lora"]),
                                     "cakey": str(files["cakey"])})
    table = G.gap_table(str(recipe), num=32, reps=1)
    assert list(table) == ["MDM (imputation)", "MDM + LoRA", "CaKey (ours)"]
    imputation = table["MDM (imputation)"]
    assert imputation[(0, 0)]["global"] < 1e-3  # imputation writes the keyframe rows themselves
    assert all(imputation[b]["global"] > 0.01 for b in imputation if b != (0, 0))
    frames = [sum(v["frames"] for v in rows.values()) for rows in table.values()]
    assert len(set(frames)) == 1 and frames[0] > 32 * 20  # every row scored on the same valid frames
