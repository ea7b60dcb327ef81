"""The scene-reading probes (eval/probes.py): the box's SDF and grid cells by the grid's own rule, the motion
measures against hand-built paths, the paired difference against a hand computation, bad probe settings,
and, on the tiny evaluation models, the probes' rows and claims in ``sceneadapt evaluate``'s results."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from sceneadapt.errors import InputError
from sceneadapt.eval.probes import (
    ProbeConfig,
    box_cells,
    box_collision_frames,
    box_sdf,
    mean_ci,
    paired_difference,
    passing_side,
    pelvis_deviation,
    share,
    travel_heading,
    turned_room_probe,
)
from sceneadapt.scene import LocalGridSpec


def _path(xs, zs) -> torch.Tensor:
    """Canonical joints (1, T, 22, 3): every joint at the pelvis's (x, 0.9, z)."""
    p = torch.stack([torch.as_tensor(xs, dtype=torch.float32), torch.full((len(xs),), 0.9),
                     torch.as_tensor(zs, dtype=torch.float32)], -1)
    return p[None, :, None].expand(1, len(xs), 22, 3).clone()


def test_box_sdf_inside_on_the_face_and_outside():
    pts = torch.tensor([[0.0, 0.5, 1.5], [0.3, 0.5, 1.5], [1.3, 0.5, 1.5], [0.0, 0.5, 2.1]], dtype=torch.float64)
    d = box_sdf(pts, (0.0, 0.5, 1.5), (0.6, 1.0, 0.6))
    np.testing.assert_allclose(d.numpy(), [-0.3, 0.0, 1.0, 0.3], atol=1e-12)


def test_box_cells_follow_the_collision_rule():
    """A cell is occupied where one of its sample points lies deeper than δ inside: a box that fills a
    cell's middle occupies it, one only grazing its edge by less than δ does not."""
    spec = LocalGridSpec(extent=((-1.2, 1.2), (0.0, 2.4), (-1.2, 1.2)), shape=(24, 24, 24))  # 10 cm cells
    cells = box_cells(spec, (0.05, 0.5, 0.05), (0.1, 1.0, 0.1))  # one column of cells, x, z in [0, 0.1]
    assert cells.shape == (24, 24, 24)
    assert cells[12, :, 12][:10].all() and not cells[12, 11:, 12].any()  # up to y = 1.0 m
    assert cells.sum(dim=1).nonzero().tolist() == [[12, 12]]
    graze = box_cells(spec, (0.0, 0.5, 0.0), (0.03, 1.0, 0.03))  # 1.5 cm each side: nothing deeper than δ = 2 cm
    assert graze.sum() == 0


def test_motion_measures_on_hand_built_paths():
    T = 31
    z = torch.linspace(0, 3, T)
    straight = _path(torch.zeros(T), z)
    detour = _path(-0.5 * torch.sin(math.pi * z / 3), z)  # bends 0.5 m to −x around z = 1.5
    both = torch.cat([straight, detour])
    lengths = torch.tensor([T, T])
    np.testing.assert_allclose(pelvis_deviation(both, lengths, 3.0), [0.0, 0.5], atol=1e-6)
    frames = box_collision_frames(both, lengths, (0.0, 0.5, 1.5), (0.6, 1.0, 0.6))
    assert frames[0] == 5 and frames[1] == 0  # straight: z in (1.2, 1.5 + 0.28) for its pelvis-height joints
    side = passing_side(both, lengths, 1.5)
    assert side[0] == 0.0 and side[1] < -0.4
    heading, travel = travel_heading(both, lengths)
    np.testing.assert_allclose(heading, [0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(travel, [3.0, 3.0], atol=1e-6)
    # frames past a clip's length are not counted
    assert box_collision_frames(both, torch.tensor([10, 10]), (0.0, 0.5, 1.5), (0.6, 1.0, 0.6)).tolist() == [0, 0]


def test_paired_difference_and_intervals_by_hand():
    a = [{"entry": np.array([0, 1, 2]), "colliding_frames": np.array([2, 4, 0]), "valid_frames": np.array([10, 10, 10])}]
    b = [{"entry": np.array([2, 0, 1]), "colliding_frames": np.array([1, 5, 4]), "valid_frames": np.array([10, 10, 10])}]
    d = paired_difference(a, b)
    diffs = np.array([0.2 - 0.5, 0.4 - 0.4, 0.0 - 0.1])
    assert d["n"] == 3 and d["mean"] == pytest.approx(diffs.mean())
    assert d["ci"] == pytest.approx(1.96 * diffs.std() / math.sqrt(3))
    s = share(np.array([True, True, False, True]))
    assert s["mean"] == 0.75 and s["ci"] == pytest.approx(1.96 * math.sqrt(0.75 * 0.25 / 4))
    assert math.isnan(mean_ci(np.zeros(0))["mean"])


def test_turned_room_probe_counts_pairs_that_turn():
    """A stand-in sampler: the first start walks +z, and −z in the turned grid (180°); the second walks −x,
    and +z in the turned grid (90°, not more); the third stands (left out)."""
    T = 20

    def sample(grids, w_s, seed, keys):
        z, still = torch.linspace(0, 1, T), torch.zeros(T)
        turned = bool(grids[0].sum() > 0)
        return torch.cat([_path(still, -z if turned else z), _path(still if turned else -z, z if turned else still),
                          _path(still, 0.1 * z)])

    res = turned_room_probe(sample, torch.zeros(3, 1, 2, 2, 2), torch.ones(3, 1, 2, 2, 2), T, 1.0, 0)
    assert res["moving_pairs"]["mean"] == 2 and res["moving_pairs"]["n"] == 3
    assert res["turned_over_90"]["mean"] == 0.5
    assert res["turn_deg"]["mean"] == pytest.approx(135.0)


def test_bad_probe_settings_are_refused():
    with pytest.raises(ValueError, match="box_distance"):
        ProbeConfig(box_distance=3.5, goal_distance=3.0)
    with pytest.raises(ValueError, match="positive"):
        ProbeConfig(box_size=(0.6, 0.0, 0.6))
    small = LocalGridSpec(extent=((-0.5, 0.5), (0.0, 2.0), (-1.0, 4.0)))
    with pytest.raises(InputError, match="outside the model's local grid"):
        ProbeConfig(box_shift=0.4).check_inside(small)  # 0.3 + 0.4 m to the side of a ±0.5 m grid
    ProbeConfig(box_shift=0.1).check_inside(small)
    with pytest.raises(InputError, match="outside"):
        ProbeConfig(goal_distance=4.5, box_distance=1.5).check_inside(small)


@pytest.mark.slow
def test_evaluate_runs_the_probes_and_judges_them(tiny_world: Path, tmp_path, capsys):
    from evaluate_fixtures import build_models, write_recipe

    from sceneadapt.commands import main

    files = build_models(tiny_world, tmp_path / "models")
    out = tmp_path / "report"
    recipe = write_recipe(tmp_path / "eval.yaml", tiny_world, files, out, tmp_path / "evalset.json",
                          probes={"enabled": True, "num": 8, "seconds": 2.0, "goal_distance": 1.6, "box_distance": 0.8,
                                  "corridor": 0.3},
                          scene={"sceneadapt": str(files["stage2"])}, inbetween={"imputation": False},
                          scene_inbetween={"enabled": False})
    assert main(["evaluate", "-c", str(recipe), "--quiet"]) == 0
    res = json.loads((out / "results.json").read_text())
    probes = {r["role"]: r["metrics"] for r in res["tables"]["probes"]}
    # SceneCo starts as the identity: the grid changes nothing, so a probe that reads nothing must say so
    turned = probes["probe_turned_room"]
    assert turned["moving_pairs"]["n"] == 8 and turned["turned_over_90"]["mean"] == 0.0 == turned["turn_deg"]["mean"]
    assert "probe_other_room" not in probes  # one room: no D(∅,S′) row
    ob = probes["probe_obstacle"]  # the tiny room has starts with a free corridor
    assert ob["detour_with_box"] == ob["detour_without_box"] and ob["box_frames"] == ob["box_frames_ws0"]
    bare = probes["probe_furniture_only"]  # the tiny world has a layout: its walls-only grids differ from the room's
    assert bare["furniture_diff"]["mean"] == 0.0 and bare["furniture_diff"]["n"] == 8  # identity SceneCo: no change
    real = next(r for r in res["tables"]["scene_t2m"] if r["role"] == "real")["metrics"]
    assert 0.0 <= real["furniture_share"]["mean"] <= 1.0
    claims = [c["claim"] for c in res["claims"]]
    assert any(c.startswith("The motion turns with the room") for c in claims)
    assert "Does the model read the room? Probes" in (out / "report.md").read_text()
    # a box the model's grid cannot hold: one line naming the option, exit 2, nothing written
    bad_out = tmp_path / "bad"
    bad = write_recipe(tmp_path / "bad.yaml", tiny_world, files, bad_out, tmp_path / "evalset.json",
                       probes={"enabled": True, "box_shift": 9.0}, scene={"sceneadapt": str(files["stage2"])})
    assert main(["evaluate", "-c", str(bad), "--quiet"]) == 2
    assert "probes: a box at 1.5 m ahead" in capsys.readouterr().err and not bad_out.exists()


def test_furniture_frames_count_collisions_at_furniture_only(tiny_world: Path):
    """A body standing inside the tiny room's first furniture piece collides there; one pushed into the solid
    beyond the walls collides but not with furniture; the walls-only SDF is free where the piece was."""
    from sceneadapt.eval.scenes import Scenes

    scenes = Scenes(tiny_world / "trumans")
    room = scenes.release.scene_list[0]
    piece = scenes.layout(room).furniture[0]
    x0, z0, x1, z1 = piece.box
    at = torch.tensor([(x0 + x1) / 2, min(piece.height / 2, 0.3), (z0 + z1) / 2])
    joints = torch.stack([at.expand(4, 22, 3), torch.tensor([50.0, 0.5, 0.0]).expand(4, 22, 3)])  # (2, 4, 22, 3)
    frames = scenes.furniture_scores(joints, torch.tensor([4, 3]), [room, room])["furniture_frames"]
    assert frames.tolist() == [4, 0]
    assert float(scenes.sdf(room).query(at[None])[0]) < -0.02 < float(scenes.walls_only_sdf(room).query(at[None])[0])
