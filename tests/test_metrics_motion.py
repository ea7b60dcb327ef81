"""KeyframeMJPE, FootSkating and SkatingRatio on hand-built motions and an independent re-implementation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sceneadapt.errors import InputError
from sceneadapt.metrics.foot_skating import FootSkating
from sceneadapt.metrics.keyframe_mjpe import KeyframeMJPE
from sceneadapt.metrics.skating_ratio import SkatingRatio

FPS = 20.0


def _standing(b: int, t: int) -> torch.Tensor:
    """(B, T, 22, 3): every joint 1 m up, the feet (10, 11) planted at 2 cm, 30 cm apart."""
    j = torch.zeros(b, t, 22, 3, dtype=torch.float64)
    j[..., 1] = 1.0
    j[:, :, 10] = torch.tensor([0.15, 0.02, 0.0], dtype=torch.float64)
    j[:, :, 11] = torch.tensor([-0.15, 0.02, 0.0], dtype=torch.float64)
    return j


def _slide(j: torch.Tensor, foot: int, speed: float, height: float, fps: float = FPS) -> torch.Tensor:
    """Move one foot along +x at ``speed`` m/s at constant ``height``."""
    j = j.clone()
    t = j.shape[1]
    j[:, :, foot, 0] = j[:, :, foot, 0] + torch.arange(t, dtype=j.dtype) * speed / fps
    j[:, :, foot, 1] = height
    return j


def _gmd_reference(joints: np.ndarray) -> np.ndarray:
    """Independent loop-level re-implementation of GMD's ratio on the whole padded array."""
    b, t = joints.shape[:2]
    out = np.zeros(b)
    for i in range(b):
        count = 0
        speeds = np.array([[np.hypot(*(joints[i, k + 1, f, [0, 2]] - joints[i, k, f, [0, 2]])) * FPS
                            for f in (10, 11)] for k in range(t - 1)])
        for k in range(t - 1):
            skate = False
            for fi, f in enumerate((10, 11)):
                window = [speeds[m, fi] if 0 <= m < t - 1 else 0.0 for m in range(k - 2, k + 3)]
                contact = joints[i, k, f, 1] < 0.05 and joints[i, k + 1, f, 1] < 0.05
                skate |= contact and speeds[k, fi] > 0.5 and np.mean(window) > 0.5
            count += skate
        out[i] = count / (t - 1)
    return out


# ------------------------------------------------------------------------------------------ FootSkating
def test_foot_sliding_on_the_floor_at_1_m_per_s_skates():
    m = FootSkating()
    m.update(_slide(_standing(2, 40), foot=10, speed=1.0, height=0.02))
    assert float(m.compute()) == pytest.approx(1.0)


@pytest.mark.parametrize("case", ["lifted_fast", "planted", "slow_slide", "hips_move"])
def test_non_skating_cases(case):
    j = _standing(2, 40)
    if case == "lifted_fast":
        j = _slide(j, foot=11, speed=3.0, height=0.30)
    elif case == "slow_slide":
        j = _slide(j, foot=11, speed=0.3, height=0.02)
    elif case == "hips_move":  # only the feet matter
        j[:, :, 0, 0] = torch.arange(40, dtype=j.dtype) * 0.2
    m = FootSkating()
    m.update(j)
    assert float(m.compute()) == 0.0


def test_foot_skating_valid_length_and_padded_denominator():
    j = _slide(_standing(1, 50), foot=10, speed=1.0, height=0.02)
    j[:, 30:] = 0.0  # padding garbage past the length
    valid = torch.arange(50)[None] < 30
    m = FootSkating()
    m.update(j, valid)
    assert float(m.compute()) == pytest.approx(1.0)
    padded = FootSkating(padded_denominator=True)
    padded.update(j, valid)
    assert float(padded.compute()) == pytest.approx(29 / 49)


def test_foot_skating_matches_reference_reimplementation():
    rng = np.random.default_rng(0)
    b, t = 4, 60
    j = _standing(b, t).numpy()
    for foot in (10, 11):  # random walk with intermittent lifts and slides
        j[:, :, foot, 0] += np.cumsum(rng.normal(scale=0.04, size=(b, t)), axis=1)
        j[:, :, foot, 2] += np.cumsum(rng.normal(scale=0.04, size=(b, t)), axis=1)
        j[:, :, foot, 1] = np.abs(rng.normal(scale=0.05, size=(b, t)))
    m = FootSkating(padded_denominator=True)
    m.update(torch.from_numpy(j))
    want = _gmd_reference(j)
    assert 0.05 < want.mean() < 0.95  # the case exercises both outcomes
    assert float(m.compute()) == pytest.approx(want.mean(), abs=1e-12)


def test_foot_skating_bad_input():
    m = FootSkating()
    with pytest.raises(InputError, match=r"\(B, T, 22, 3\)"):
        m.update(torch.zeros(2, 10, 24, 3))
    j = _standing(2, 10)
    j[0, 3, 10, 1] = float("nan")
    with pytest.raises(InputError, match="NaN"):
        m.update(j)
    with pytest.raises(InputError, match="shape"):
        m.update(_standing(2, 10), torch.ones(2, 9, dtype=torch.bool))
    with pytest.raises(InputError, match="prefix"):
        m.update(_standing(1, 10), torch.tensor([[True, False] * 5]))


# ------------------------------------------------------------------------------------------ SkatingRatio
def test_skating_ratio_needs_both_feet_sliding_low():
    base = _standing(1, 30)
    both = _slide(_slide(base, 10, 0.2, 0.02), 11, 0.2, 0.02)  # 1 cm/frame > 5 mm/frame
    one = _slide(base, 10, 0.2, 0.02)
    lifted = _slide(_slide(base, 10, 0.2, 0.2), 11, 0.2, 0.2)
    for joints, want in ((both, 1.0), (one, 0.0), (lifted, 0.0), (base, 0.0)):
        m = SkatingRatio()
        m.update(joints)
        assert float(m.compute()) == pytest.approx(want)


def test_skating_ratio_keeps_the_threshold_speed_at_another_fps():
    # 0.12 m/s: above the 0.1 m/s that 5 mm/frame at 20 fps means, below 5 mm/frame at 30 fps
    joints = _slide(_slide(_standing(1, 30), 10, 0.12, 0.02, fps=30), 11, 0.12, 0.02, fps=30)
    at30 = SkatingRatio(fps=30)
    at30.update(joints)
    assert float(at30.compute()) == pytest.approx(1.0)
    per_frame_at_30 = SkatingRatio(fps=30, thresh_fps=30)
    per_frame_at_30.update(joints)
    assert float(per_frame_at_30.compute()) == 0.0


# ------------------------------------------------------------------------------------------ KeyframeMJPE
def test_keyframe_mjpe_known_offsets_and_padding():
    b, t = 2, 20
    gt = torch.randn(b, t, 22, 3, dtype=torch.float64)
    key = torch.zeros(b, t, dtype=torch.bool)
    key[:, ::5] = True  # frames 0, 5, 10, 15
    pred = gt.clone()
    pred[:, :, :, 0] += 0.3  # every joint 30 cm off everywhere ...
    pred[key] = gt[key] + torch.tensor([0.0, 0.04, 0.03], dtype=torch.float64)  # ... 5 cm at keyframes
    valid = torch.ones(b, t, dtype=torch.bool)
    valid[1, 12:] = False  # sequence 1 has 12 frames: keyframes 0, 5, 10
    pred[1, 12:] += 100.0  # padded frames must not count
    m = KeyframeMJPE()
    m.update(pred[:1].float(), gt[:1].float(), key[:1], valid[:1])
    m.update(pred[1:].float(), gt[1:].float(), key[1:], valid[1:])
    out = m.compute()
    assert float(out["key"]) == pytest.approx(0.05, abs=1e-6)
    want_all = ((4 * 0.05 + 16 * 0.3) / 20 + (3 * 0.05 + 9 * 0.3) / 12) / 2
    assert float(out["all"]) == pytest.approx(want_all, abs=1e-6)


def test_keyframe_mjpe_bad_input():
    m = KeyframeMJPE()
    gt = torch.zeros(2, 10, 22, 3)
    with pytest.raises(InputError, match="key_mask must have shape"):
        m.update(gt, gt, torch.ones(2, 9, dtype=torch.bool))
    with pytest.raises(InputError, match="bool"):
        m.update(gt, gt, torch.ones(2, 10))
    with pytest.raises(InputError, match="gt_joints has"):
        m.update(gt, torch.zeros(2, 11, 22, 3), torch.ones(2, 10, dtype=torch.bool))
    bad = gt.clone()
    bad[0, 0, 0, 0] = float("nan")
    with pytest.raises(InputError, match="NaN"):
        m.update(bad, gt, torch.ones(2, 10, dtype=torch.bool))


def test_foot_skating_on_a_real_humanml3d_clip_matches_reference(hml_sample):
    joints = np.load(hml_sample / "new_joints" / "012314.npy", allow_pickle=False).astype(np.float64)  # (170, 22, 3)
    m = FootSkating(padded_denominator=True)
    m.update(torch.from_numpy(joints)[None])
    got = float(m.compute())
    assert got == pytest.approx(float(_gmd_reference(joints[None])[0]), abs=1e-12)
    assert got < 0.2  # released mocap: feet rarely slide
    s = SkatingRatio()
    s.update(torch.from_numpy(joints)[None])
    assert 0.0 <= float(s.compute()) < 0.2
