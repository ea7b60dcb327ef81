"""FID / R-precision / MM-Dist / Diversity / MultiModality against independent computations."""

from __future__ import annotations

import math
import os
import socket
import tempfile

import numpy as np
import pytest
import scipy.linalg
import torch
from scipy.special import gammaln

from sceneadapt.errors import InputError
from sceneadapt.metrics import functional as F
from sceneadapt.metrics.diversity import Diversity
from sceneadapt.metrics.fid import FID
from sceneadapt.metrics.mm_dist import MMDist
from sceneadapt.metrics.multimodality import MultiModality
from sceneadapt.metrics.r_precision import RPrecision


def _rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


def _reference_fid(a: np.ndarray, b: np.ndarray) -> float:
    """The T2M recipe: np.cov + scipy.linalg.sqrtm of the product, 1e-6 diagonal fallback."""
    mu1, mu2 = a.mean(0), b.mean(0)
    s1, s2 = np.cov(a, rowvar=False), np.cov(b, rowvar=False)
    covmean = scipy.linalg.sqrtm(s1 @ s2)
    if not np.isfinite(covmean).all():
        off = np.eye(len(s1)) * 1e-6
        covmean = scipy.linalg.sqrtm((s1 + off) @ (s2 + off))
    covmean = np.real(covmean)
    return float(((mu1 - mu2) ** 2).sum() + np.trace(s1) + np.trace(s2) - 2 * np.trace(covmean))


def _closed_form_fid(mu1, s1, mu2, s2) -> float:
    root = np.real(scipy.linalg.sqrtm(s1 @ s2))
    return float(((mu1 - mu2) ** 2).sum() + np.trace(s1 + s2 - 2 * root))


def _mean_chi(d: int) -> float:
    return math.sqrt(2) * math.exp(gammaln((d + 1) / 2) - gammaln(d / 2))


# ------------------------------------------------------------------------------------------ FID
def test_fid_of_a_set_with_itself_is_zero():
    x = torch.from_numpy(_rng().normal(size=(400, 32))).float()
    m = FID()
    m.update(x[:150], real=True)
    m.update(x[150:], real=True)
    m.update(x, real=False)
    assert abs(float(m.compute())) < 1e-8


def test_fid_matches_closed_form_of_known_gaussians():
    rng = _rng(1)
    d = 6
    a = rng.normal(size=(d, d))
    s1 = a @ a.T / d + 0.5 * np.eye(d)
    s2 = np.diag(np.linspace(0.5, 2.0, d))
    mu1, mu2 = np.zeros(d), np.full(d, 0.7)
    x = rng.multivariate_normal(mu1, s1, size=40000)
    y = rng.multivariate_normal(mu2, s2, size=40000)
    m = FID()
    m.update(torch.from_numpy(x).float(), real=True)
    m.update(torch.from_numpy(y).float(), real=False)
    got = float(m.compute())
    want = _closed_form_fid(mu1, s1, mu2, s2)
    assert got == pytest.approx(want, rel=0.05)
    # and the same number as the reference's sqrtm recipe on the same samples
    assert got == pytest.approx(_reference_fid(x.astype(np.float32).astype(np.float64),
                                               y.astype(np.float32).astype(np.float64)), rel=1e-6)


def test_frechet_distance_of_rank_deficient_covariances_is_finite_and_correct():
    # 512-d embeddings with fewer samples than dims: covariances are singular, sqrtm's weak spot
    rng = _rng(2)
    x, y = rng.normal(size=(100, 512)), rng.normal(size=(120, 512)) + 0.1
    got = F.fid(x, y)
    assert np.isfinite(got)
    assert got == pytest.approx(_reference_fid(x, y), rel=1e-4)


def test_fid_rejects_bad_input():
    m = FID()
    with pytest.raises(InputError, match="NaN"):
        m.update(torch.tensor([[0.0, float("nan")], [1.0, 2.0]]), real=True)
    with pytest.raises(InputError, match=r"shape \(N, D\)"):
        m.update(torch.zeros(3, 4, 5), real=True)
    with pytest.raises(InputError, match="real must be True or False"):
        m.update(torch.zeros(3, 4), real=1)
    m.update(torch.randn(5, 4), real=True)
    with pytest.raises(InputError, match="expected 4"):
        m.update(torch.randn(5, 3), real=False)
    with pytest.raises(InputError, match="needs both"):
        m.compute()


# ------------------------------------------------------------------------------------------ R-precision
def _numpy_r_precision(t: np.ndarray, m: np.ndarray, k: int) -> np.ndarray:
    """Independent re-implementation: explicit loops over batches and texts."""
    n_used = len(t) // 32 * 32
    hits = np.zeros(k)
    for s in range(0, n_used, 32):
        tb, mb = t[s:s + 32], m[s:s + 32]
        for i in range(32):
            d = np.array([np.sqrt(((tb[i] - mb[j]) ** 2).sum()) for j in range(32)])
            rank = int((d < d[i]).sum())  # how many motions are strictly nearer than the match
            hits[rank:] += rank < k
    return hits[:k] / n_used


def test_r_precision_of_perfectly_matched_embeddings_is_one():
    x = torch.randn(96, 16)
    m = RPrecision(top_k=3)
    m.update(x, x.clone())
    assert torch.equal(m.compute(), torch.ones(3, dtype=torch.float64))


def test_r_precision_matches_numpy_reimplementation_in_given_order():
    rng = _rng(3)
    t = rng.normal(size=(100, 8))
    mo = t + rng.normal(scale=0.9, size=t.shape)  # noisy matches: hits at every rank
    got = F.r_precision(t, mo, top_k=3, seed=None)
    want = _numpy_r_precision(t, mo, 3)
    np.testing.assert_allclose(got, want, atol=1e-12)
    assert 0.05 < got[0] < got[1] < got[2] < 1.0
    unordered = RPrecision(top_k=3, seed=None)
    unordered.update(torch.from_numpy(t), torch.from_numpy(mo))
    np.testing.assert_allclose(unordered.compute().numpy(), want, atol=1e-6)


def test_r_precision_metric_is_order_independent_and_matches_its_batches():
    rng = _rng(4)
    t = rng.normal(size=(130, 8)).astype(np.float32)
    mo = (t + rng.normal(scale=0.9, size=t.shape)).astype(np.float32)
    m = RPrecision(top_k=3, seed=7)
    m.update(torch.from_numpy(t[:70]), torch.from_numpy(mo[:70]))
    m.update(torch.from_numpy(t[70:]), torch.from_numpy(mo[70:]))
    got = m.compute().numpy()
    perm = rng.permutation(len(t))
    m2 = RPrecision(top_k=3, seed=7)
    m2.update(torch.from_numpy(t[perm]), torch.from_numpy(mo[perm]))
    np.testing.assert_array_equal(m2.compute().numpy(), got)
    order = F.canonical_order(np.concatenate([t, mo], 1), seed=7)
    np.testing.assert_allclose(got, _numpy_r_precision(t[order].astype(np.float64),
                                                       mo[order].astype(np.float64), 3), atol=1e-12)


def test_r_precision_constructed_ranks():
    # motions at 10·e_j; texts 8..31 sit next to their motion (rank 0); text i < 8 lies between
    # motion i and motion i+8, nearer to i+8 (6.4 vs 7.8 away, all others 12.3): rank 1
    mo = 10.0 * np.eye(32)
    t = mo + 0.01
    for i in range(8):
        t[i] = 0.45 * mo[i] + 0.55 * mo[i + 8]
    got = F.r_precision(np.tile(t, (3, 1)), np.tile(mo, (3, 1)), top_k=3, seed=None)
    np.testing.assert_allclose(got, [24 / 32, 1.0, 1.0], atol=1e-12)


def test_r_precision_bad_input():
    m = RPrecision()
    m.update(torch.randn(31, 4), torch.randn(31, 4))
    with pytest.raises(InputError, match="at least 32"):
        m.compute()
    with pytest.raises(InputError, match="NaN"):
        m.update(torch.full((2, 4), float("nan")), torch.zeros(2, 4))
    with pytest.raises(InputError, match="rows"):
        m.update(torch.zeros(3, 4), torch.zeros(2, 4))
    with pytest.raises(InputError, match="features"):
        m.update(torch.zeros(3, 4), torch.zeros(3, 5))
    with pytest.raises(InputError, match="top_k"):
        RPrecision(top_k=0)


# ------------------------------------------------------------------------------------------ MM-Dist
def test_mm_dist_closed_form():
    rng = _rng(5)
    t = rng.normal(size=(50, 10))
    direction = rng.normal(size=(50, 10))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    radius = np.linspace(0.5, 3.0, 50)
    mo = t + radius[:, None] * direction
    m = MMDist()
    m.update(torch.from_numpy(t[:20]), torch.from_numpy(mo[:20]))
    m.update(torch.from_numpy(t[20:]), torch.from_numpy(mo[20:]))
    assert float(m.compute()) == pytest.approx(radius.mean(), rel=1e-9)
    with pytest.raises(InputError, match="NaN"):
        m.update(torch.tensor([[float("inf")] * 10]), torch.zeros(1, 10))


# ------------------------------------------------------------------------------------------ Diversity, MM
def test_diversity_matches_gaussian_expectation():
    d, n, sigma = 64, 2000, 1.5
    x = torch.from_numpy(_rng(6).normal(scale=sigma, size=(n, d)))
    m = Diversity(pairs=300, seed=3)
    m.update(x.float())
    # E|x - y| for x, y ~ N(0, σ²I) is σ·√2·E[chi_d]; a draw pairs an index with itself w.p. 1/n
    want = (1 - 1 / n) * sigma * math.sqrt(2) * _mean_chi(d)
    assert float(m.compute()) == pytest.approx(want, rel=0.03)
    same = Diversity(pairs=10)
    same.update(torch.ones(20, 4))
    assert float(same.compute()) == 0.0


def test_diversity_is_seeded_order_independent_and_needs_enough_samples():
    x = torch.randn(400, 8)
    a, b = Diversity(pairs=300, seed=1), Diversity(pairs=300, seed=1)
    a.update(x)
    b.update(x[torch.randperm(400)])
    assert float(a.compute()) == float(b.compute())
    small = Diversity(pairs=300)
    small.update(torch.randn(300, 8))
    with pytest.raises(InputError, match="more than pairs=300"):
        small.compute()
    with pytest.raises(InputError, match="NaN"):
        small.update(torch.tensor([[float("nan")] * 8]))


def test_multimodality_matches_gaussian_expectation():
    d, n_cap, n_gen, sigma = 32, 60, 30, 0.8
    rng = _rng(7)
    centres = rng.normal(scale=10.0, size=(n_cap, 1, d))
    emb = (centres + rng.normal(scale=sigma, size=(n_cap, n_gen, d))).reshape(-1, d)
    ids = np.repeat(np.arange(n_cap), n_gen)
    m = MultiModality(pairs=10, seed=0)
    m.update(torch.from_numpy(emb).float(), torch.from_numpy(ids))
    want = (1 - 1 / n_gen) * sigma * math.sqrt(2) * _mean_chi(d)
    assert float(m.compute()) == pytest.approx(want, rel=0.04)


def test_multimodality_bad_input():
    m = MultiModality(pairs=10)
    with pytest.raises(InputError, match="integer tensor"):
        m.update(torch.zeros(4, 3), torch.zeros(4))
    with pytest.raises(InputError, match="integer tensor"):
        m.update(torch.zeros(4, 3), torch.zeros(3, dtype=torch.long))
    m.update(torch.randn(15, 3), torch.tensor([0] * 10 + [1] * 5))
    with pytest.raises(InputError, match="caption id 1 has 5"):
        m.compute()


# ------------------------------------------------------------------------------------------ DDP
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ddp_data():
    g = torch.Generator().manual_seed(11)
    real = torch.randn(97, 16, generator=g)
    fake = torch.randn(90, 16, generator=g) * 1.3 + 0.2
    text = torch.randn(101, 16, generator=g)
    motion = text + 0.8 * torch.randn(101, 16, generator=g)
    ids = torch.arange(60) % 4
    mm = torch.randn(60, 16, generator=g) + ids[:, None].float()
    return real, fake, text, motion, mm, ids


def _all_metrics():
    return FID(), RPrecision(top_k=3, seed=5), MMDist(), Diversity(pairs=50, seed=2), MultiModality(pairs=10, seed=2)


def _feed(metrics, real, fake, text, motion, mm, ids):
    fid, rp, mmd, div, mmod = metrics
    fid.update(real, real=True)
    fid.update(fake, real=False)
    rp.update(text, motion)
    mmd.update(text, motion)
    div.update(fake)
    mmod.update(mm, ids)


def _results(metrics) -> list[np.ndarray]:
    return [np.atleast_1d(m.compute().numpy()) for m in metrics]


def _ddp_worker(rank: int, world: int, port: int, out_path: str) -> None:
    import torch.distributed as dist

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    dist.init_process_group("gloo", rank=rank, world_size=world)
    try:
        torch.set_num_threads(1)
        real, fake, text, motion, mm, ids = _ddp_data()
        # uneven, interleaved shards: rank 0 gets rows 0, 2, 4..., rank 1 the rest
        shard = [x[rank::world] for x in (real, fake, text, motion, mm, ids)]
        metrics = _all_metrics()
        _feed(metrics, *shard)
        results = _results(metrics)
        if rank == 0:
            np.savez(out_path, *results)
    finally:
        dist.destroy_process_group()


@pytest.mark.ddp
@pytest.mark.slow
def test_two_process_ddp_equals_one_process():
    import torch.multiprocessing as mp

    single = _all_metrics()
    _feed(single, *_ddp_data())
    want = _results(single)
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "ddp.npz")
        mp.spawn(_ddp_worker, args=(2, _free_port(), out), nprocs=2, join=True)
        with np.load(out) as got:
            got = [got[f"arr_{i}"] for i in range(len(want))]
    for name, g, w in zip(["FID", "RPrecision", "MMDist", "Diversity", "MultiModality"], got, want):
        np.testing.assert_allclose(g, w, rtol=1e-9, atol=1e-12, err_msg=name)
