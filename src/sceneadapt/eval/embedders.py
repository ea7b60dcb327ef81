"""The evaluator's co-embeddings of motion and text (R-precision, FID, MM-Dist and Diversity read them).

The evaluators take *relative* features (:func:`sceneadapt.eval.data.to_relative` converts the stages'
global-root output) and normalise with their own statistics: the ``HumanML3DDataModule`` state a
``sceneadapt fit`` checkpoint of a :class:`ContrastiveEvaluator` carries, or ``t2m_mean/std`` for the
released T2M evaluator (docs/facts.md §8.2).
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol, Sequence

import numpy as np
import torch

from sceneadapt.datamodules.batch import lengths_to_pad_mask
from sceneadapt.errors import InputError

EMBED_CHUNK = 256


class Embedder(Protocol):
    """Evaluator co-embeddings: ``motion(rel_features (B, T, 263) raw, lengths (B,)) -> (B, E)`` and
    ``text(captions, tokens) -> (B, E)`` as float32 numpy arrays."""

    kind: str
    dim: int

    def motion(self, rel_features: torch.Tensor, lengths: torch.Tensor) -> np.ndarray: ...

    def text(self, captions: Sequence[str], tokens: Sequence[str]) -> np.ndarray: ...


class ContrastiveEmbedder:
    """A :class:`~sceneadapt.metrics.evaluator.ContrastiveEvaluator` checkpoint and its statistics."""

    kind = "contrastive"

    def __init__(self, model, mean: np.ndarray, std: np.ndarray):
        from sceneadapt.text import build_text_encoder

        self.model = model.eval()
        self.mean, self.std = torch.as_tensor(mean, dtype=torch.float32), torch.as_tensor(std, dtype=torch.float32)
        self.dim = int(model.hparams.embed_dim)
        self.text_encoder_name = str(model.hparams.text_encoder)
        self._text_encoder = build_text_encoder(self.text_encoder_name)

    @torch.inference_mode()
    def motion(self, rel_features: torch.Tensor, lengths: torch.Tensor) -> np.ndarray:
        x = (rel_features.float() - self.mean) / self.std
        pad = lengths_to_pad_mask(lengths, x.shape[1])
        x = x.masked_fill(pad[..., None], 0.0)
        out = [self.model.embed_motion(x[i:i + EMBED_CHUNK], pad[i:i + EMBED_CHUNK]) for i in range(0, len(x), EMBED_CHUNK)]
        return torch.cat(out).numpy().astype(np.float32)

    @torch.inference_mode()
    def text(self, captions: Sequence[str], tokens: Sequence[str]) -> np.ndarray:
        emb = self._text_encoder.encode(list(captions)).float()
        return self.model.embed_text(emb).numpy().astype(np.float32)


class T2MEmbedder:
    """The released T2M evaluator (a folder, layout in :mod:`sceneadapt.metrics.evaluator.t2m`)."""

    kind = "t2m"

    def __init__(self, model):
        self.model, self.dim = model.eval(), 512

    @torch.inference_mode()
    def motion(self, rel_features: torch.Tensor, lengths: torch.Tensor) -> np.ndarray:
        return self.model.embed_motion(rel_features.float(), lengths).numpy().astype(np.float32)

    @torch.inference_mode()
    def text(self, captions: Sequence[str], tokens: Sequence[str]) -> np.ndarray:
        return self.model.embed_text(list(tokens)).numpy().astype(np.float32)


def _datamodule_stats(ckpt: dict, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """The relative-feature statistics a ``sceneadapt fit`` evaluator checkpoint carries."""
    for value in ckpt.values():
        if isinstance(value, dict) and isinstance(value.get("normalizer"), dict):
            if value.get("abs_root", False):
                raise InputError(path, "the evaluator was trained on global-root features (abs_root: true); "
                                       "evaluators take relative features (train it with abs_root: false)")
            norm = value["normalizer"]
            return np.asarray(norm["mean"], np.float32), np.asarray(norm["std"], np.float32)
    raise InputError(path, "holds no DataModule normalisation statistics (train it with `sceneadapt fit -c "
                           "recipes/evaluator.yaml` on a HumanML3DDataModule)")


def load_embedder(kind: str, path: str | Path) -> Embedder:
    """Load the evaluator named by a recipe; a file of the wrong kind raises :class:`InputError`."""
    path = Path(path)
    if kind == "t2m":
        from sceneadapt.metrics.evaluator import T2MEvaluator

        return T2MEmbedder(T2MEvaluator.from_checkpoint(path))
    from sceneadapt.metrics.evaluator import ContrastiveEvaluator
    from sceneadapt.stages.checkpoint import read_checkpoint

    ckpt = read_checkpoint(path)
    if ckpt.get("sceneadapt_class"):
        raise InputError(path, f"checkpoint holds a {ckpt['sceneadapt_class']}, expected a ContrastiveEvaluator")
    hp = {k: v for k, v in ckpt["hyper_parameters"].items() if not k.startswith("_")}
    class_path = str(ckpt["hyper_parameters"].get("_class_path", "ContrastiveEvaluator"))
    if not class_path.endswith("ContrastiveEvaluator"):
        raise InputError(path, f"checkpoint holds a {class_path}, expected a ContrastiveEvaluator")
    try:
        model = ContrastiveEvaluator(**hp)
        model.load_state_dict(ckpt["state_dict"], strict=True)
    except (TypeError, RuntimeError) as e:
        raise InputError(path, f"not a ContrastiveEvaluator checkpoint ({str(e).splitlines()[0][:160]})") from None
    mean, std = _datamodule_stats(ckpt, path)
    return ContrastiveEmbedder(model, mean, std)
