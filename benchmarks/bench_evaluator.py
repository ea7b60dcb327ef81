"""Evaluator throughput: embeddings/s of the T2M and the contrastive evaluator at B=32, T=196.

Randomly initialised networks of the real sizes (throughput does not depend on the weights). The
table gives embeddings/s, the ratio to the T2M motion encoder (baseline, same process), the
analytic FLOPs per embedding and the achieved FLOP/s as a fraction of a measured fp32 matmul peak.

    .venv/bin/python benchmarks/bench_evaluator.py [--device cpu|cuda] [--batch 32] [--frames 196] [--repeats 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from sceneadapt.metrics.evaluator import ContrastiveEvaluator, GloveVocabulary, T2MEvaluator


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def _time(fn, device: torch.device, repeats: int, best: bool = False) -> float:
    """Median (or best) seconds per call after one warm-up call."""
    with torch.inference_mode():
        fn()
        _sync(device)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            _sync(device)
            times.append(time.perf_counter() - t0)
    return float(np.min(times) if best else np.median(times))


def _matmul_peak(device: torch.device, n: int = 2048) -> float:
    a, b = torch.randn(n, n, device=device), torch.randn(n, n, device=device)
    return 2 * n**3 / _time(lambda: a @ b, device, 10, best=True)  # best of 10: a peak, not a typical


def _t2m_motion_flops(t: int) -> float:
    """Multiply-adds ×2 per sample: two convs, out_net, input_emb, BiGRU over t/4 units, head."""
    t2, t4 = t // 2, t // 4
    macs = t2 * 512 * 259 * 4 + t4 * 512 * 512 * 4 + t4 * 512 * 512 + t4 * 512 * 1024
    macs += 2 * t4 * 3 * 1024 * (1024 + 1024) + 2048 * 1024 + 1024 * 512
    return 2.0 * macs


def _t2m_text_flops(n_tokens: int, padded: int = 22) -> float:
    macs = padded * (15 * 300 + 300 * 512) + 2 * n_tokens * 3 * 512 * (512 + 512) + 1024 * 512 + 512 * 512
    return 2.0 * macs


def _contrastive_motion_flops(t: int, hp: dict) -> float:
    """Conv stem (T → T/downsample), pre-norm layers (QKV+out, FFN 2w, attention), head."""
    w, f, ds = hp["width"], hp["features"], hp["downsample"]
    if ds == 1:
        stem = t * f * w
    else:
        stem = (t // 2) * f * w * 4 + ((t // 4) * w * w * 4 if ds == 4 else 0)
    tu = t // ds
    per_layer = tu * (4 * w * w + 2 * w * 2 * w) + 2 * tu * tu * w
    return 2.0 * (stem + hp["layers"] * per_layer + w * hp["embed_dim"])


def _contrastive_text_flops(hp: dict) -> float:
    return 2.0 * (hp["text_dim"] * hp["width"] + hp["width"] * hp["embed_dim"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--frames", type=int, default=196)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    device, b, t = torch.device(args.device), args.batch, args.frames
    torch.manual_seed(0)
    rng = np.random.default_rng(0)

    words = ["unk", "sos", "eos"] + [f"w{i}" for i in range(997)]
    vocab = GloveVocabulary.checked(rng.normal(size=(len(words), 300)).astype(np.float32),
                                    {w: i for i, w in enumerate(words)})
    t2m = T2MEvaluator(vocabulary=vocab).to(device)
    contrastive = ContrastiveEvaluator().to(device).eval()
    hp = dict(contrastive.hparams)

    feats = torch.randn(b, t, 263, device=device)
    lengths = torch.full((b,), t, dtype=torch.int64, device=device)
    n_tokens = 12
    tokens = [" ".join(f"w{rng.integers(3, 1000)}/NOUN" for _ in range(n_tokens - 2)) for _ in range(b)]
    pad_mask = torch.zeros(b, t, dtype=torch.bool, device=device)
    text_emb = torch.randn(b, hp["text_dim"], device=device)

    peak = _matmul_peak(device)
    rows = [
        ("T2M motion (baseline)", lambda: t2m.embed_motion(feats, lengths), _t2m_motion_flops(t)),
        ("T2M text (incl. word/POS lookup)", lambda: t2m.embed_text(tokens), _t2m_text_flops(n_tokens)),
        ("Contrastive motion", lambda: contrastive.embed_motion(feats, pad_mask), _contrastive_motion_flops(t, hp)),
        ("Contrastive text", lambda: contrastive.embed_text(text_emb), _contrastive_text_flops(hp)),
    ]
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else f"CPU ({torch.get_num_threads()} threads)"
    print(f"evaluator embeddings/s on {name}, B={b}, T={t}, torch {torch.__version__}; "
          f"fp32 matmul peak {peak / 1e9:.1f} GFLOP/s")
    print(f"| {'encoder':34} | {'emb/s':>10} | {'vs T2M motion':>13} | {'GFLOP/emb':>9} | {'% of peak':>9} |")
    print(f"|{'-' * 36}|{'-' * 12}|{'-' * 15}|{'-' * 11}|{'-' * 11}|")
    base = None
    for label, fn, flops in rows:
        sec = _time(fn, device, args.repeats)
        rate = b / sec
        base = base or rate
        print(f"| {label:34} | {rate:10.1f} | {rate / base:12.2f}x | {flops / 1e9:9.4f} | "
              f"{100 * rate * flops / peak:8.1f}% |")


if __name__ == "__main__":
    main()
