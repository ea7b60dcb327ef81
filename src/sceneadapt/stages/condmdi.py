"""``CondMDI``: the Table 3 baseline of Cohan et al. (2024), the whole MDM trained with the keyframes and their
mask as extra input channels (docs/facts.md §3.2), here fine-tuned from a Stage 0 checkpoint.

Input. Each frame's input is widened from ``x_t`` to ``[x_t, keyframes · mask, mask]`` (263 + 263 + 1). The
widened projection is ``W_x x_t + W_k [keyframes · mask, mask]``: ``W_x`` is the backbone's own input layer, and
``W_k`` (:class:`KeyframeInput`, zero-initialised, no bias) is added to the frame tokens where the backbone's
first block reads them (its :class:`~sceneadapt.backbones.BackboneSpec` says where), by a forward pre-hook, so
MDM's forward is unchanged and any backbone of the protocol takes it. In MDM that is after the positional
encoding, which is added too, so the sum is the widened layer's (only the encoding's dropout misses the new
term). At step 0 the model is its Stage 0 base exactly. CondMDI's own network pastes the keyframes into ``x_t`` instead; giving them their own channels keeps
that starting point (no frame of ``x_t`` is replaced) and lets the network learn how much to trust them.

Training (CondMDI's scheme): ``num_keyframes`` distinct frames drawn uniformly within each clip (its
``random_frames``: 20), the whole mask dropped per clip with probability ``keyframe_mask_prob`` (0.1), the
Stage 0 loss over every frame, observed ones included. The text is Stage 0's: the backbone trains in train
mode, with its dropout and its text dropout (``cond_mask_prob``, the CFG training). Every weight trains.

Sampling: the keyframes through the widened input at every step, nothing imputed (CondMDI's Table 3 row has a
keyframe error); text, when given, is guided at ``w_t`` with the keyframes in both terms (CondMDI guides the text
only); without text it is the null text, one term, as the Stage 1 rows sample.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any, Iterator, Sequence

import torch
from torch import Tensor, nn

from sceneadapt.adapters.inject import match_blocks
from sceneadapt.backbones.spec import BackboneSpec
from sceneadapt.config import plain
from sceneadapt.datamodules.batch import lengths_to_pad_mask, sampling_pad_mask
from sceneadapt.diffusion import Guidance, GuidedDenoiser, LossConfig, SamplingConfig, stack_conditions
from sceneadapt.diffusion.samplers import SamplingOptions
from sceneadapt.errors import InputError
from sceneadapt.stages.adapted import BASE_KEYS
from sceneadapt.stages.checkpoint import base_hparams, load_stage
from sceneadapt.stages.common import NFEATS, Conditions, Denoising, MotionDiffusionModule
from sceneadapt.stages.inbetween import predict_inbetween, stage1_keyframes
from sceneadapt.stages.optim import OptimConfig


def random_keyframe_mask(lengths: Tensor, T: int, num: int, generator: torch.Generator | None = None) -> Tensor:
    """CondMDI's training keyframes: ``(B, T)`` bool with ``num`` distinct frames drawn uniformly within each of
    ``lengths (B,)`` (every frame of a shorter clip), never past a length."""
    if num < 1:
        raise InputError("num_keyframes", f"must be >= 1, got {num}")
    pad = lengths_to_pad_mask(lengths.cpu(), T)
    scores = torch.rand(lengths.shape[0], T, generator=generator).masked_fill(pad, 2.0)  # padding drawn last
    picked = scores.topk(min(num, T), dim=1, largest=False).indices
    mask = torch.zeros(lengths.shape[0], T, dtype=torch.bool).scatter_(1, picked, True) & ~pad
    return mask.to(lengths.device)


class KeyframeInput(nn.Module):
    """The widened input's new part: ``[keyframes · mask, mask] (B, T, 264)`` projected to the backbone width by
    ``proj`` (zero-initialised, no bias: no keyframes adds nothing) and added to the frame tokens of the first
    block's input (after the spec's ``prefix_tokens``, in its ``layout``) while :meth:`given` holds them."""

    def __init__(self, nfeats: int, spec: BackboneSpec):
        super().__init__()
        self.proj = nn.Linear(nfeats + 1, spec.width, bias=False)
        nn.init.zeros_(self.proj.weight)
        self.prefix, self.seq_first = spec.prefix_tokens, spec.layout == "seq_first"
        self._given: tuple[Tensor, Tensor] | None = None

    @contextlib.contextmanager
    def given(self, keyframes: Tensor, key_mask: Tensor) -> Iterator[None]:
        """Feed ``keyframes (B, T, 263)`` at ``key_mask (B, T)`` to the backbone calls inside the block."""
        saved, self._given = self._given, (keyframes, key_mask)
        try:
            yield
        finally:
            self._given = saved

    def add_to_tokens(self, block: nn.Module, args: tuple, kwargs: dict) -> tuple[tuple, dict] | None:
        """Forward pre-hook of the first block: its token input ``args[0]`` plus the projected keyframe channels."""
        if self._given is None:
            return None
        keyframes, key_mask = self._given
        m = key_mask[..., None].to(keyframes.dtype)
        extra = self.proj(torch.cat([keyframes * m, m], dim=-1))  # (B, T, d)
        tokens, P = args[0], self.prefix
        if self.seq_first:
            extra = extra.transpose(0, 1)
        frames = tokens.shape[0 if self.seq_first else 1] - P
        if frames != extra.shape[0 if self.seq_first else 1]:
            raise InputError("CondMDI", f"the first block sees {frames} frame tokens, the keyframes have "
                                        f"{extra.shape[0 if self.seq_first else 1]} frames")
        dim = 0 if self.seq_first else 1
        head, body = tokens.narrow(dim, 0, P), tokens.narrow(dim, P, frames)
        return (torch.cat([head, body + extra.to(body.dtype)], dim=dim), *args[1:]), kwargs


class CondMDI(MotionDiffusionModule):
    """Args:
        base_ckpt: the Stage 0 (:class:`~sceneadapt.stages.TextToMotion`) checkpoint it starts from: the
            backbone's weights, statistics and architecture (:data:`~sceneadapt.stages.adapted.BASE_KEYS`).
        num_keyframes: keyframes drawn per training clip (CondMDI: 20).
        keyframe_mask_prob: per-clip probability of training with no keyframes at all (CondMDI: 0.1).
        optim, losses, sampling: as in :class:`~sceneadapt.stages.common.MotionDiffusionModule`.
        architecture: the base's :data:`~sceneadapt.stages.adapted.BASE_KEYS` values, recorded from ``base_ckpt``
            (its checkpoints hold the whole network, so :func:`~sceneadapt.stages.load_stage` rebuilds one from
            them without the base file); give it instead of ``base_ckpt`` only to build an untrained one.
    """

    def __init__(self, base_ckpt: str | None = None, num_keyframes: int = 20, keyframe_mask_prob: float = 0.1,
                 optim: OptimConfig = OptimConfig(), losses: LossConfig = LossConfig(),
                 sampling: SamplingConfig = SamplingConfig(), architecture: dict[str, Any] | None = None):
        ckpt = None
        if base_ckpt is not None:
            if architecture is not None:
                raise InputError("architecture", "comes from base_ckpt: give one of the two")
            ckpt, hp = base_hparams(base_ckpt)
            architecture = {k: hp[k] for k in BASE_KEYS if k in hp}
        elif architecture is None:
            raise InputError("base_ckpt", "CondMDI starts from a Stage 0 checkpoint: give base_ckpt")
        unknown = sorted(set(architecture) - set(BASE_KEYS))
        if unknown:
            raise InputError("architecture", f"takes only {', '.join(BASE_KEYS)}; got {unknown}")
        super().__init__(**architecture, optim=optim, losses=losses, sampling=sampling)
        self.save_config()
        self.hparams["architecture"] = plain(dict(architecture))  # self-describing (see ``architecture``)
        if num_keyframes < 1:
            raise InputError("num_keyframes", f"must be >= 1, got {num_keyframes}")
        if not 0.0 <= keyframe_mask_prob < 1.0:
            raise InputError("keyframe_mask_prob", f"must be in [0, 1), got {keyframe_mask_prob}")
        self.num_keyframes, self.keyframe_mask_prob = int(num_keyframes), float(keyframe_mask_prob)
        if ckpt is not None:
            self._load_base(base_ckpt, ckpt["state_dict"])
        spec = self.backbone.backbone_spec()
        self.keyframe_input = KeyframeInput(NFEATS, spec)
        first_block = match_blocks(self.backbone, spec)[0][1]
        first_block.register_forward_pre_hook(self.keyframe_input.add_to_tokens, with_kwargs=True)

    def _load_base(self, path: str, state: dict[str, Tensor]) -> None:
        """The Stage 0 module's state (backbone, ``mean``, ``std``) into this one's."""
        base = {k: v for k, v in state.items() if k.startswith("backbone.") or k in ("mean", "std")}
        missing, unexpected = self.load_state_dict(base, strict=False)
        if missing or unexpected:
            raise InputError(path, f"state does not fit a Stage 0 model: missing {missing[:5]}, unexpected {unexpected[:5]}")

    @classmethod
    def _from_checkpoint(cls, hp: dict[str, Any], ckpt: dict[str, Any], path: Path) -> "CondMDI":
        """Rebuild from the recorded architecture (a load-time ``text_encoder=`` replaces its own), never re-reading
        the base checkpoint: this checkpoint's state holds the whole network."""
        hp = dict(hp)
        architecture = dict(hp.pop("architecture", None) or {})
        architecture.update({k: hp.pop(k) for k in BASE_KEYS if k in hp})
        if not architecture:
            raise InputError(path, "a CondMDI checkpoint without its recorded architecture")
        return super()._from_checkpoint({**hp, "base_ckpt": None, "architecture": architecture}, ckpt, path)

    # ------------------------------------------------------------------ denoiser
    def denoise(self, x_t: Tensor, t: Tensor, text_emb: Tensor, keyframes: Tensor, key_mask: Tensor,
                pad_mask: Tensor | None, uncond: bool | Tensor = False) -> Tensor:
        """x̂0 ``(B, T, 263)`` of ``x_t`` with ``text_emb (B, D)`` and the keyframes ``(B, T, 263)`` at ``key_mask (B, T)``."""
        mp = None if pad_mask is None else self.backbone_pad_mask(pad_mask)
        with self.keyframe_input.given(keyframes, key_mask):
            return self.predict_x0(x_t, t, text_emb, pad_mask=mp, uncond=uncond)

    def training_keyframes(self, lengths: Tensor, T: int, generator: torch.Generator | None = None,
                           drop: bool = True) -> Tensor:
        """``(B, T)`` CondMDI's training mask: :func:`random_keyframe_mask`, each clip's emptied with probability
        ``keyframe_mask_prob`` when ``drop``."""
        mask = random_keyframe_mask(lengths, T, self.num_keyframes, generator)
        if drop and self.keyframe_mask_prob:
            kept = torch.rand(lengths.shape[0], generator=generator) >= self.keyframe_mask_prob
            mask = mask & kept.to(mask.device)[:, None]
        return mask

    def training_step(self, batch: dict, batch_idx: int) -> Tensor:
        x0, pad = batch["motion"], batch["pad_mask"]
        key_mask = self.training_keyframes(batch["lengths"], x0.shape[1])
        x_t, t = self.noisy(x0)
        losses = self.loss(x0, self.denoise(x_t, t, batch["text_emb"], x0, key_mask, pad), pad)
        self.log_losses("train", losses, x0.shape[0])
        return self.frame_weighted(losses["loss"], batch)

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        x0, pad = batch["motion"], batch["pad_mask"]
        g = torch.Generator().manual_seed(3000 + batch_idx)  # the same keyframes, steps and noise every epoch
        key_mask = self.training_keyframes(batch["lengths"], x0.shape[1], generator=g, drop=False)
        t = torch.randint(0, self.schedule.num_timesteps, (x0.shape[0],), generator=g).to(x0.device)
        x_t = self.schedule.q_sample(x0, t, torch.randn(x0.shape, generator=g).to(x0))
        losses = self.loss(x0, self.denoise(x_t, t, batch["text_emb"], x0, key_mask, pad), pad)
        self.log_losses(self.eval_prefix, losses, x0.shape[0])

    # ------------------------------------------------------------------ sampling
    def denoiser(self, conditions: Conditions, lengths: Tensor | Sequence[int], sampling: SamplingOptions) -> Denoising:
        """The motion between ``conditions.keyframes (B, T, 263)`` at ``key_mask (B, T)`` (module docstring): the
        null text in one term without ``text_emb``; with it, text guidance at ``sampling.w_t`` (None: the module's)."""
        keyframes, key_mask, pad = stage1_keyframes(self, conditions, lengths)
        B = key_mask.shape[0]
        text = conditions.text_emb
        if text is not None and tuple(text.shape) != (B, self.text_dim):
            raise InputError("text_emb", f"expected ({B}, {self.text_dim}) for {B} keyframe rows, got {tuple(text.shape)}")
        w = 1.0 if text is None else self.guidance if sampling.w_t is None else sampling.w_t
        text = torch.zeros(B, self.text_dim, device=self.device) if text is None else text.to(self.device, torch.float32)
        term = {"text_emb": text, "keyframes": keyframes, "key_mask": key_mask, "pad_mask": sampling_pad_mask(pad)}
        null = text.abs().sum(-1) == 0
        if w == 1.0:
            guidance, cond = Guidance.conditional(), {**term, "uncond": null}
        else:
            ones = torch.ones(B, dtype=torch.bool, device=self.device)
            guidance, cond = Guidance.text(w), stack_conditions([{**term, "uncond": ones}, {**term, "uncond": null}])

        def model_fn(x, t, c):
            return self.denoise(x, t, c["text_emb"], c["keyframes"], c["key_mask"], c["pad_mask"], c["uncond"])

        return Denoising(GuidedDenoiser(model_fn, guidance), cond, pad, keys=(keyframes, key_mask))

    def predict_step(self, batch: dict, batch_idx: int) -> dict[str, Any]:
        """The batch's clips inbetweened from its ``key_mask``, or from training keyframes (no dropout) without one."""
        return predict_inbetween(self, batch, batch_idx, lambda lengths, T, g: self.training_keyframes(lengths, T, g, drop=False))


def load_condmdi(path: str | Path, base: MotionDiffusionModule) -> CondMDI:
    """A CondMDI checkpoint for rows compared with ``base`` (the Stage 0 model the evaluation normalises its clips
    with): refused, naming the file, when its statistics or feature form differ from the base's."""
    model = load_stage(path, CondMDI)
    same = torch.equal(model.mean.cpu(), base.mean.cpu()) and torch.equal(model.std.cpu(), base.std.cpu())
    if not same or model.abs_root != base.abs_root:
        raise InputError(path, "was trained on other normalisation statistics or features than the recipe's stage0 "
                               "(fine-tune it from that Stage 0 checkpoint)")
    return model
