"""Normalizer: released statistics, the reference group-averaged std, persistence, bad files."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sceneadapt.errors import InputError
from sceneadapt.motion import FEATURE_GROUPS, Normalizer


@pytest.fixture(scope="module")
def released(hml_sample):
    return Normalizer.from_files(hml_sample / "Mean.npy", hml_sample / "Std.npy")


def test_released_stats_are_group_averaged(released):
    for group in FEATURE_GROUPS.values():
        assert np.ptp(released.std[group]) < 1e-6


def test_round_trip_numpy_and_torch(released, hml_sample):
    f = np.load(hml_sample / "new_joint_vecs" / "012314.npy")
    n = released.normalize(f)
    assert n.dtype == np.float32
    np.testing.assert_allclose(released.denormalize(n), f, atol=1e-5)
    t = torch.from_numpy(f).double()
    nt = released.normalize(t)
    assert nt.dtype == torch.float64
    np.testing.assert_allclose(nt.numpy(), (f - released.mean) / released.std, rtol=1e-6, atol=1e-6)
    assert torch.allclose(released.denormalize(nt), t, atol=1e-9)
    if torch.cuda.is_available():
        assert released.normalize(t.cuda()).device.type == "cuda"


def test_from_features_reference_procedure(hml_sample):
    clips = [np.load(hml_sample / "new_joint_vecs" / f"{c}.npy") for c in ("012314", "000612")]
    nan_clip = np.full((5, 263), np.nan)
    norm = Normalizer.from_features(iter(clips + [nan_clip]))
    stacked = np.concatenate(clips).astype(np.float64)
    np.testing.assert_allclose(norm.mean, stacked.mean(0), rtol=1e-5, atol=1e-6)
    raw_std = stacked.std(0)
    for group in FEATURE_GROUPS.values():
        np.testing.assert_allclose(norm.std[group], raw_std[group].mean(), rtol=1e-5)


def test_from_features_refuses_constant_groups():
    clip = np.random.default_rng(0).normal(size=(20, 263))
    clip[:, 259:] = 1.0
    with pytest.raises(InputError, match=r"\['contacts'\] are constant"):
        Normalizer.from_features([clip])


def test_dict_and_save(released, tmp_path):
    again = Normalizer.from_dict({k: torch.from_numpy(v) for k, v in released.to_dict().items()})
    np.testing.assert_array_equal(again.mean, released.mean)
    released.save(tmp_path / "stats")
    loaded = Normalizer.from_files(tmp_path / "stats" / "Mean.npy", tmp_path / "stats" / "Std.npy")
    np.testing.assert_array_equal(loaded.std, released.std)
    assert sorted(p.name for p in (tmp_path / "stats").iterdir()) == ["Mean.npy", "Std.npy"]


def test_bad_stat_files(hml_sample, tmp_path):
    mean = hml_sample / "Mean.npy"
    np.save(tmp_path / "short.npy", np.ones(262, dtype=np.float32))
    with pytest.raises(InputError, match=r"short\.npy: expected shape \(263\), got \(262,\)"):
        Normalizer.from_files(mean, tmp_path / "short.npy")
    zeros = np.ones(263, dtype=np.float32)
    zeros[[5, 9]] = 0
    np.save(tmp_path / "zero.npy", zeros)
    with pytest.raises(InputError, match=r"zero\.npy: std has 2 zero or negative entries \(first at index 5\)"):
        Normalizer.from_files(mean, tmp_path / "zero.npy")
    (tmp_path / "cut.npy").write_bytes(mean.read_bytes()[:300])
    with pytest.raises(InputError, match=r"cut\.npy: not a valid \.npy"):
        Normalizer.from_files(tmp_path / "cut.npy", tmp_path / "zero.npy")
    with pytest.raises(InputError, match=r"\(\.\.\., 263\)"):
        Normalizer(np.zeros(263), np.ones(263)).normalize(np.zeros((3, 10)))
