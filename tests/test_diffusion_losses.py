"""sceneadapt.diffusion.losses: masked L2 on x0 plus L_joints / L_vel through forward kinematics."""

from __future__ import annotations

import pytest
import torch

from sceneadapt.diffusion import masked_l2, x0_losses
from sceneadapt.errors import InputError

MEAN = torch.linspace(-0.5, 0.5, 263)
STD = torch.linspace(0.5, 1.5, 263)


def standin_joints(features: torch.Tensor, abs_root: bool) -> torch.Tensor:
    """A differentiable stand-in for FK: root (1:4) + ric (4:67) -> (..., T, 22, 3), nonlinear."""
    root = features[..., 1:4]
    ric = features[..., 4:67].unflatten(-1, (21, 3)) + root[..., None, :]
    return torch.cat([root[..., None, :], torch.tanh(ric)], dim=-2)


def batch(B=3, T=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    x0 = torch.randn(B, T, 263, generator=g)
    pad = torch.zeros(B, T, dtype=torch.bool)
    pad[1, 5:] = True
    pad[2, 2:] = True
    x0[pad] = 0.0  # zero past each length, as the batch format says
    return x0, pad


def test_zero_for_perfect_prediction():
    x0, pad = batch()
    out = x0_losses(x0, x0.clone(), pad, mean=MEAN, std=STD, joints_fn=standin_joints)
    assert set(out) == {"loss", "l2", "joints", "vel"}
    assert all(float(v) == 0.0 for v in out.values())


def test_padded_frames_are_masked():
    x0, pad = batch()
    g = torch.Generator().manual_seed(1)
    pred = x0 + 0.1 * torch.randn(x0.shape, generator=g)
    garbage = pred.clone()
    garbage[pad] = 1e3 * torch.randn(int(pad.sum()), 263, generator=g)
    a = x0_losses(x0, pred, pad, mean=MEAN, std=STD, joints_fn=standin_joints)
    b = x0_losses(x0, garbage, pad, mean=MEAN, std=STD, joints_fn=standin_joints)
    for k in a:
        torch.testing.assert_close(a[k], b[k])
    assert float(x0_losses(x0, garbage, None, mean=MEAN, std=STD, joints_fn=standin_joints)["l2"]) > 1e3


def test_l2_is_mdm_masked_l2():
    x0, pad = batch()
    pred = x0 + 0.5
    valid = ~pad
    want = (0.25 * valid.sum() * 263) / (valid.sum() * 263)
    assert float(masked_l2(x0, pred, valid)) == pytest.approx(float(want))
    out = x0_losses(x0, pred, pad, lambda_joints=0, lambda_vel=0)  # pure MDM: no stats, no FK needed
    assert float(out["loss"]) == pytest.approx(0.25) and float(out["joints"]) == 0.0


def test_geometric_terms_and_weights():
    x0, pad = batch()
    pred = x0.clone()
    pred[0, 3, 1] += 1.0  # move the root x of one valid frame of sample 0 by std[1] metres
    out = x0_losses(x0, pred, pad, mean=MEAN, std=STD, joints_fn=standin_joints, lambda_joints=2.0, lambda_vel=10.0)
    j = standin_joints(x0 * STD + MEAN, True)
    jh = standin_joints(pred * STD + MEAN, True)
    valid = ~pad
    want_j = ((j - jh).square().sum((-1, -2)) * valid).sum() / (valid.sum() * 66)
    vv = valid[:, 1:] & valid[:, :-1]
    dv = (j[:, 1:] - j[:, :-1]) - (jh[:, 1:] - jh[:, :-1])
    want_v = (dv.square().sum((-1, -2)) * vv).sum() / (vv.sum() * 66)
    torch.testing.assert_close(out["joints"], want_j)
    torch.testing.assert_close(out["vel"], want_v)
    torch.testing.assert_close(out["loss"], out["l2"] + 2.0 * want_j + 10.0 * want_v)
    assert float(out["vel"]) > 0


def test_velocity_pairs_need_both_frames_valid():
    x0, pad = batch()
    pred = x0.clone()
    pred[1, 5:] += 5.0  # only padded frames of sample 1 (length 5) change
    out = x0_losses(x0, pred, pad, mean=MEAN, std=STD, joints_fn=standin_joints)
    assert float(out["vel"]) == 0.0 and float(out["joints"]) == 0.0


def test_gradients_flow_through_fk():
    x0, pad = batch()
    pred = (x0 + 0.1).requires_grad_(True)
    out = x0_losses(x0, pred, pad, mean=MEAN, std=STD, joints_fn=standin_joints, lambda_vel=100.0)
    out["loss"].backward()
    assert pred.grad is not None and float(pred.grad[:, :, 4:67].abs().sum()) > 0
    assert float(pred.grad[pad].abs().sum()) == 0.0


def test_bad_input():
    x0, pad = batch()
    with pytest.raises(InputError, match="loss: x0 and x0_hat must both be"):
        x0_losses(x0, x0[:, :4], pad, mean=MEAN, std=STD, joints_fn=standin_joints)
    with pytest.raises(InputError, match="pad_mask must be bool"):
        x0_losses(x0, x0, pad.float(), mean=MEAN, std=STD, joints_fn=standin_joints)
    with pytest.raises(InputError, match="need the normalisation mean and std"):
        x0_losses(x0, x0, pad, joints_fn=standin_joints)


def test_default_fk_is_the_motion_package_on_a_real_clip(hml_sample):
    """Through ``sceneadapt.motion.joints_from_features`` (global root): shifting the root x of every
    frame by δ metres moves every joint by δ, so L_joints = δ²/3 (mean over x, y, z) and L_vel = 0."""
    import numpy as np

    from sceneadapt.motion import to_abs_root

    feats = torch.from_numpy(to_abs_root(np.load(hml_sample / "new_joint_vecs" / "012314.npy")))[None, :60]
    pad = torch.zeros(1, 60, dtype=torch.bool)
    pad[0, 50:] = True
    ident = dict(mean=torch.zeros(263), std=torch.ones(263))
    pred = feats.clone()
    pred[..., 1] += 0.2
    out = x0_losses(feats, pred, pad, **ident)
    assert float(out["joints"]) == pytest.approx(0.04 / 3, rel=1e-5)
    assert float(out["vel"]) == pytest.approx(0.0, abs=1e-10)
    assert float(x0_losses(feats, feats.clone(), pad, **ident)["loss"]) == 0.0
    turned = feats.clone().requires_grad_(True)
    loss = x0_losses(feats, turned + torch.tensor([0.1] + [0.0] * 262), pad, **ident)  # turn the root
    assert loss["joints"].item() > 0 and loss["vel"].item() > 0
    loss["loss"].backward()
    assert float(turned.grad[0, :50, 4:67].abs().sum()) > 0 and float(turned.grad[0, 50:].abs().sum()) == 0
