"""The official T2M text–motion evaluator (Guo et al. 2022) and a pickle-free loader for its release.

Architecture (docs/facts.md §5.1), written here from those facts; the submodule and parameter
names follow the released checkpoint's state-dict layout so ``finest.tar`` loads as is:

- ``movement_encoder`` = MovementConvEncoder(259, 512, 512): motion without the 4 foot-contact
  dims, normalised with the evaluator's own ``t2m_mean/std``; two Conv1d(k4, s2, p1) → Dropout 0.2
  → LeakyReLU 0.2 (4× temporal downsampling = the unit length), then Linear(512, 512).
- ``motion_encoder`` = MotionEncoderBiGRUCo(512, 1024, 512): Linear → BiGRU over ``length // 4``
  steps (learned initial state) → concat last fwd/bwd states → Linear, LayerNorm, LeakyReLU, Linear.
- ``text_encoder`` = TextEncoderBiGRUCo(300, 15, 512, 512): POS one-hot → Linear(15, 300) added to
  the GloVe vector, Linear(300, 512) → BiGRU(512) → the same head to 512.

Checkpoint: a dict with ``movement_encoder``, ``text_encoder``, ``motion_encoder`` state dicts
(other entries such as ``epoch`` or optimiser states are ignored), read with
``torch.load(weights_only=True)``. Expected folder layout for :meth:`T2MEvaluator.from_checkpoint`::

    DIR/finest.tar              (or DIR/text_mot_match/model/finest.tar, DIR/t2m/text_mot_match/model/finest.tar)
    DIR/t2m_mean.npy, DIR/t2m_std.npy     (MDM's dataset/t2m_{mean,std}.npy, shape (263,))
    DIR/glove/our_vab_data.npy, DIR/glove/our_vab_idx.json   (see metrics/evaluator/glove.py)

Unlike the reference wrapper, outputs keep the input order (packing uses ``enforce_sorted=False``).
Frames at or past each length are zeroed in normalised space, as the reference's ground-truth
loader pads; its generated-motion path passes the generator's frames past the length instead, which
can differ only through the convolutions' receptive field at the last unit.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn.utils.rnn import pack_padded_sequence

from sceneadapt.errors import InputError
from sceneadapt.io import load_npy
from sceneadapt.metrics.evaluator.glove import POS_CLASSES, WORD_DIM, GloveVocabulary

__all__ = ["T2MEvaluator", "MovementConvEncoder", "MotionEncoderBiGRUCo", "TextEncoderBiGRUCo"]

FEATURES = 263
UNIT_LENGTH = 4
EMBED_DIM = 512
CHECKPOINT_CANDIDATES = ("finest.tar", "text_mot_match/model/finest.tar", "t2m/text_mot_match/model/finest.tar")
ARCHITECTURE = ("MovementConvEncoder(259, 512, 512), MotionEncoderBiGRUCo(512, 1024, 512), "
                "TextEncoderBiGRUCo(300, 15, 512, 512)")


class MovementConvEncoder(nn.Module):
    """(B, T, in) → (B, T // 4, out): two stride-2 convolutions, then a per-step linear."""

    def __init__(self, input_size: int, hidden_size: int, output_size: int):
        super().__init__()
        self.main = nn.Sequential(
            nn.Conv1d(input_size, hidden_size, 4, 2, 1), nn.Dropout(0.2), nn.LeakyReLU(0.2),
            nn.Conv1d(hidden_size, output_size, 4, 2, 1), nn.Dropout(0.2), nn.LeakyReLU(0.2),
        )
        self.out_net = nn.Linear(output_size, output_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out_net(self.main(x.transpose(1, 2)).transpose(1, 2))


class _BiGRUCo(nn.Module):
    """Linear → BiGRU (learned initial state) over ``lengths`` steps → head on the last states."""

    def __init__(self, input_size: int, hidden_size: int, output_size: int):
        super().__init__()
        self.input_emb = nn.Linear(input_size, hidden_size)
        self.gru = nn.GRU(hidden_size, hidden_size, batch_first=True, bidirectional=True)
        self.output_net = nn.Sequential(
            nn.Linear(hidden_size * 2, hidden_size), nn.LayerNorm(hidden_size), nn.LeakyReLU(0.2),
            nn.Linear(hidden_size, output_size),
        )
        self.hidden = nn.Parameter(torch.randn(2, 1, hidden_size))

    def _encode(self, x: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        packed = pack_padded_sequence(self.input_emb(x), lengths.cpu(), batch_first=True, enforce_sorted=False)
        _, last = self.gru(packed, self.hidden.expand(-1, x.shape[0], -1).contiguous())  # (2, B, H)
        return self.output_net(torch.cat([last[0], last[1]], dim=-1))


class MotionEncoderBiGRUCo(_BiGRUCo):
    """movements (B, T', 512), lengths (B,) in units of 4 frames → (B, 512)."""

    def forward(self, movements: torch.Tensor, unit_lengths: torch.Tensor) -> torch.Tensor:
        return self._encode(movements, unit_lengths)


class TextEncoderBiGRUCo(_BiGRUCo):
    """word_emb (B, L, 300), pos_onehot (B, L, 15), lengths (B,) → (B, 512)."""

    def __init__(self, word_size: int, pos_size: int, hidden_size: int, output_size: int):
        super().__init__(word_size, hidden_size, output_size)
        self.pos_emb = nn.Linear(pos_size, word_size)

    def forward(self, word_emb: torch.Tensor, pos_onehot: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        return self._encode(word_emb + self.pos_emb(pos_onehot), lengths)


class T2MEvaluator(nn.Module):
    """The T2M evaluator: ``embed_motion`` and ``embed_text`` → 512-d co-embeddings.

    ``mean``/``std`` (263,) are the evaluator's normalisation statistics (``t2m_mean/std``, not
    HumanML3D's Mean/Std: docs/facts.md §8.2); ``vocabulary`` is needed for :meth:`embed_text`.
    Always in eval mode with frozen parameters: it is a measuring instrument, never trained here.
    """

    def __init__(self, mean: torch.Tensor | np.ndarray | None = None, std: torch.Tensor | np.ndarray | None = None,
                 vocabulary: GloveVocabulary | None = None):
        super().__init__()
        self.movement_encoder = MovementConvEncoder(FEATURES - 4, 512, 512)
        self.motion_encoder = MotionEncoderBiGRUCo(512, 1024, EMBED_DIM)
        self.text_encoder = TextEncoderBiGRUCo(WORD_DIM, len(POS_CLASSES), 512, EMBED_DIM)
        mean = torch.zeros(FEATURES) if mean is None else torch.as_tensor(mean, dtype=torch.float32)
        std = torch.ones(FEATURES) if std is None else torch.as_tensor(std, dtype=torch.float32)
        if mean.shape != (FEATURES,) or std.shape != (FEATURES,) or not bool((std > 0).all()):
            raise InputError("T2MEvaluator", f"mean/std must be ({FEATURES},) with std > 0")
        self.register_buffer("mean", mean, persistent=False)
        self.register_buffer("std", std, persistent=False)
        self.vocabulary = vocabulary
        self.requires_grad_(False)
        self.eval()

    def train(self, mode: bool = True) -> "T2MEvaluator":
        # dropout must stay off whatever a surrounding LightningModule does
        return super().train(False)

    # ----------------------------------------------------------------------------- embedding
    @torch.no_grad()
    def embed_motion(self, features: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """features (B, T, 263) **denormalised** HumanML3D features, lengths (B,) → (B, 512).

        Normalises with t2m_mean/std, zeroes frames at or past each length (as the reference's
        zero padding in normalised space), drops the 4 contact dims and encodes ``length // 4``
        units. Lengths must be in [4, T].
        """
        where = "T2MEvaluator.embed_motion"
        if not isinstance(features, torch.Tensor) or features.ndim != 3 or features.shape[2] != FEATURES:
            got = tuple(features.shape) if isinstance(features, torch.Tensor) else type(features).__name__
            raise InputError(where, f"features must have shape (B, T, {FEATURES}), got {got}")
        b, t, _ = features.shape
        lengths = _check_lengths(where, lengths, b, low=UNIT_LENGTH, high=t)
        if not bool(torch.isfinite(features).all()):
            raise InputError(where, f"features contain {int((~torch.isfinite(features)).sum())} NaN/inf values")
        x = (features.to(self.mean) - self.mean) / self.std
        x = x * (torch.arange(t, device=x.device)[None, :] < lengths.to(x.device)[:, None])[..., None]
        movements = self.movement_encoder(x[..., :-4])
        return self.motion_encoder(movements, lengths // UNIT_LENGTH)

    @torch.no_grad()
    def embed_text(self, tokens: list[str]) -> torch.Tensor:
        """tokens: B HumanML3D ``word/POS`` token fields → (B, 512)."""
        if self.vocabulary is None:
            raise InputError("T2MEvaluator.embed_text", "no GloVe vocabulary loaded (use from_checkpoint)")
        words, pos, lengths = self.vocabulary.batch(tokens)
        return self.embed_text_vectors(words, pos, lengths)

    @torch.no_grad()
    def embed_text_vectors(self, word_emb: torch.Tensor, pos_onehot: torch.Tensor,
                           lengths: torch.Tensor) -> torch.Tensor:
        """word_emb (B, L, 300), pos_onehot (B, L, 15), lengths (B,) in [1, L] → (B, 512)."""
        where = "T2MEvaluator.embed_text"
        n_pos = len(POS_CLASSES)
        if word_emb.ndim != 3 or word_emb.shape[2] != WORD_DIM or pos_onehot.shape != (*word_emb.shape[:2], n_pos):
            raise InputError(where, f"expected word_emb (B, L, {WORD_DIM}) and pos_onehot (B, L, {n_pos}), "
                             f"got {tuple(word_emb.shape)} and {tuple(pos_onehot.shape)}")
        lengths = _check_lengths(where, lengths, word_emb.shape[0], low=1, high=word_emb.shape[1])
        return self.text_encoder(word_emb.to(self.mean), pos_onehot.to(self.mean), lengths)

    # ----------------------------------------------------------------------------- loading
    @classmethod
    def from_checkpoint(cls, directory: str | os.PathLike, *, glove_dir: str | os.PathLike | None = None,
                        stats_dir: str | os.PathLike | None = None) -> "T2MEvaluator":
        """Load the released evaluator from ``directory`` (layout in the module docstring)."""
        directory = Path(directory)
        ckpt = next((directory / c for c in CHECKPOINT_CANDIDATES if (directory / c).is_file()), None)
        if ckpt is None:
            looked = ", ".join(CHECKPOINT_CANDIDATES)
            raise InputError(directory, f"no evaluator checkpoint found (looked for {looked})")
        stats_dir = directory if stats_dir is None else Path(stats_dir)
        mean = load_npy(stats_dir / "t2m_mean.npy", shape=(FEATURES,), finite=True, dtype_kind="f")
        std = load_npy(stats_dir / "t2m_std.npy", shape=(FEATURES,), finite=True, dtype_kind="f")
        if not (std > 0).all():
            raise InputError(stats_dir / "t2m_std.npy", f"{int((std <= 0).sum())} entries are not > 0")
        vocabulary = GloveVocabulary.from_dir(directory / "glove" if glove_dir is None else glove_dir)
        evaluator = cls(mean.astype(np.float32), std.astype(np.float32), vocabulary)
        evaluator.load_released_state(ckpt)
        return evaluator

    def load_released_state(self, path: str | os.PathLike) -> None:
        """Load a ``finest.tar``-style checkpoint; every fault is an InputError naming the file."""
        from sceneadapt.io import load_torch_file

        path = Path(path)
        ckpt = load_torch_file(path, "evaluator checkpoint")
        if not isinstance(ckpt, dict):
            raise InputError(path, f"expected a dict of state dicts, got {type(ckpt).__name__}")
        parts = {"movement_encoder": self.movement_encoder, "text_encoder": self.text_encoder,
                 "motion_encoder": self.motion_encoder}
        missing = [p for p in parts if p not in ckpt]
        if missing:
            raise InputError(path, f"missing {', '.join(missing)} (a T2M text_mot_match checkpoint has "
                             f"{', '.join(parts)}; found {', '.join(map(str, list(ckpt)[:8])) or 'nothing'})")
        for name, module in parts.items():
            state = ckpt[name]
            _check_state(path, name, module, state)
            module.load_state_dict(state, strict=True)


def _check_lengths(where: str, lengths: torch.Tensor, batch: int, low: int, high: int) -> torch.Tensor:
    if (not isinstance(lengths, torch.Tensor) or lengths.shape != (batch,) or lengths.is_floating_point()
            or lengths.dtype == torch.bool):
        got = f"{lengths.dtype} {tuple(lengths.shape)}" if isinstance(lengths, torch.Tensor) else type(lengths).__name__
        raise InputError(where, f"lengths must be an integer tensor of shape ({batch},), got {got}")
    if batch and not bool(((lengths >= low) & (lengths <= high)).all()):
        raise InputError(where, f"lengths must lie in [{low}, {high}], got min {int(lengths.min())}, "
                         f"max {int(lengths.max())}")
    return lengths.long()


def _check_state(path: Path, part: str, module: nn.Module, state: object) -> None:
    """Name missing/unexpected keys and shape mismatches in one line (another architecture)."""
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise InputError(path, f"{part} is not a state dict of tensors")
    want = module.state_dict()
    missing = [k for k in want if k not in state]
    unexpected = [k for k in state if k not in want]
    shapes = [f"{k} {tuple(state[k].shape)} (expected {tuple(v.shape)})"
              for k, v in want.items() if k in state and state[k].shape != v.shape]
    problems = []
    if missing:
        problems.append(f"missing keys {missing[:4]}{' …' if len(missing) > 4 else ''}")
    if unexpected:
        problems.append(f"unexpected keys {unexpected[:4]}{' …' if len(unexpected) > 4 else ''}")
    if shapes:
        problems.append(f"shape mismatch {'; '.join(shapes[:3])}{' …' if len(shapes) > 3 else ''}")
    if problems:
        raise InputError(path, f"{part}: {', '.join(problems)} — not the T2M HumanML3D evaluator ({ARCHITECTURE})")
    bad = [k for k, v in state.items() if not v.is_floating_point() or not bool(torch.isfinite(v).all())]
    if bad:
        raise InputError(path, f"{part}: non-float or non-finite values in {bad[:4]}")
