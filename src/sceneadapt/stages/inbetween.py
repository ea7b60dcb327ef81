"""Stage 1: ``Inbetweening``, adapting a frozen Stage 0 MDM to keyframes (paper §"Stage 1").

Training (paper "Training" paragraph): the text is replaced by the null embedding, the keyframe mask
has one keyframe every ``s_k`` frames with a random phase and the first and last frames always set
(:func:`~sceneadapt.stages.common.sample_keyframe_mask`), and the loss is the Stage 0 loss. Only the
adapter trains.

Adapters (``adapter=``):

- ``"cakey"``: the paper's CaKey layers (``cakey.sparse``, ``.adaptive``, ``.time_embedding``, ``.modulator``
  switch the rows of Supplementary Table 7); keyframes reach the model through CaKey only.
- ``"lora"``: the "MDM + LoRA" baseline of Table 3 (``lora.rank``, ``lora.alpha``). LoRA carries no keyframe input of its own, so
  keyframes enter as CondMDI does (docs/facts.md §3.2): the keyframe frames of ``x_t`` are replaced
  by the clean keyframes, in training and at every sampling step, and x̂0 is imputed at keyframes.

``keyframe_loss_weight`` (default 0: the paper's loss) adds ``λ_key · L_key``, the loss over the keyframe
rows alone (:meth:`Inbetweening.keyframe_loss`).
Keyframe rows are ~5% of the frames, so under the plain Stage 0 loss the adapter's gradient is mostly
about the frames in between and keyframe fidelity comes late (the paper trains 200k steps); the CPU
demo recipe (800 steps) weights them up. Measured in benchmarks/RESULTS.md ("Demo recipes: learning-rate schedule and the Stage 1
keyframe term").

MDM's imputation baseline needs no training: ``TextToMotion.sample(..., keyframes=, key_mask=)``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal, Sequence

import torch
from torch import Tensor

from sceneadapt.adapters import CaKeyConfig, LoRAConfig, inject
from sceneadapt.diffusion import Guidance, GuidedDenoiser, Imputation
from sceneadapt.errors import InputError
from sceneadapt.stages.adapted import AdaptedStage
from sceneadapt.stages.common import check_lengths, lengths_to_pad_mask, sample_keyframe_mask, sampling_pad_mask


class Inbetweening(AdaptedStage):
    """Args:
        base_ckpt: Stage 0 (:class:`~sceneadapt.stages.TextToMotion`) checkpoint.
        adapter: ``"cakey"`` or ``"lora"``: which of the two configs below is attached.
        cakey: the CaKey switches of Supplementary Table 7 (:class:`~sceneadapt.adapters.CaKeyConfig`).
        lora: the LoRA baseline's size (:class:`~sceneadapt.adapters.LoRAConfig`).
        keyframe_stride: ``s_k`` (paper: 20, one keyframe per second at 20 fps).
        keyframe_loss_weight: ``λ_key`` of the extra keyframe-row term (:meth:`keyframe_loss`; 0: the paper's loss).
        optim, losses, sampling: :class:`~sceneadapt.stages.adapted.AdaptedStage`'s (paper: AdamW 1e-4;
            λ 1 and 100); ``sampling.steps``/``sampler`` are ``predict_step``'s.
    """

    def __init__(
        self,
        base_ckpt: str,
        adapter: Literal["cakey", "lora"] = "cakey",
        cakey: CaKeyConfig = CaKeyConfig(),
        lora: LoRAConfig = LoRAConfig(rank=16, alpha=16.0),
        keyframe_stride: int = 20,
        keyframe_loss_weight: float = 0.0,
        **kwargs: Any,
    ):
        super().__init__(base_ckpt, **kwargs)
        if adapter not in ("cakey", "lora"):
            raise InputError("adapter", f"must be 'cakey' or 'lora', got {adapter!r}")
        self.adapter_kind, self.keyframe_stride = adapter, keyframe_stride
        if keyframe_loss_weight < 0:
            raise InputError("keyframe_loss_weight", f"must be >= 0, got {keyframe_loss_weight}")
        self.keyframe_loss_weight = float(keyframe_loss_weight)
        config = CaKeyConfig.coerce(cakey, "cakey") if adapter == "cakey" else LoRAConfig.coerce(lora, "lora")
        self.handle = inject(self.backbone, self.backbone.backbone_spec(), {adapter: config})

    @property
    def keyframes_in_input(self) -> bool:
        return self.adapter_kind == "lora"

    # ------------------------------------------------------------------ denoiser
    def denoise(self, x_t: Tensor, t: Tensor, keyframes: Tensor, key_mask: Tensor, pad_mask: Tensor) -> Tensor:
        """x̂0 with null text and the keyframes ``(B, T, 263)`` at ``key_mask (B, T)``."""
        if self.keyframes_in_input:
            x_t = torch.where(key_mask[..., None], keyframes, x_t)
        null_text = torch.zeros(x_t.shape[0], self.text_dim, device=x_t.device)
        return self.adapted_call(x_t, t, null_text, True, pad_mask, keyframes=keyframes, key_mask=key_mask)

    def training_step(self, batch: dict, batch_idx: int) -> Tensor:
        x0, pad = batch["motion"], batch["pad_mask"]
        key_mask = sample_keyframe_mask(batch["lengths"], x0.shape[1], self.keyframe_stride)
        x_t, t = self.noisy(x0)
        losses = self.keyframe_loss(x0, self.denoise(x_t, t, x0, key_mask, pad), pad, key_mask)
        self.log_losses("train", losses, x0.shape[0])
        return losses["loss"]

    def keyframe_loss(self, x0: Tensor, x0_hat: Tensor, pad: Tensor, key_mask: Tensor) -> dict[str, Tensor]:
        """The Stage 0 loss plus ``λ_key · L_key``: over keyframe rows only, the feature L2 plus
        ``λ_joints`` times the joint-position L2 in metres² (logged as ``key_l2`` and ``key_joints``).

        The joint term is there because the global root is 2 of 263 normalised channels but moves
        every joint: a feature L2 alone leaves the keyframes' root tens of centimetres off."""
        losses = self.loss(x0, x0_hat, pad)
        key = key_mask & ~pad
        if not bool(key.any()):
            losses["key_l2"] = losses["key_joints"] = x0.new_zeros(())
            return losses
        target, pred = x0[key], x0_hat[key]  # (N, 263)
        losses["key_l2"] = ((pred - target) ** 2).mean()
        if self.abs_root:  # a frame's joints depend on that frame alone
            j, j_hat = (self.to_joints(r[:, None])[:, 0] for r in (target, pred))  # (N, 22, 3)
            losses["key_joints"] = ((j_hat - j) ** 2).sum(-1).mean()
        else:  # relative root: positions integrate every earlier frame
            losses["key_joints"] = x0.new_zeros(())
        if self.keyframe_loss_weight:
            key_loss = losses["key_l2"] + self.lambda_joints * losses["key_joints"]
            losses["loss"] = losses["loss"] + self.keyframe_loss_weight * key_loss
        return losses

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        x0, pad = batch["motion"], batch["pad_mask"]
        g = torch.Generator().manual_seed(2000 + batch_idx)
        key_mask = sample_keyframe_mask(batch["lengths"].cpu(), x0.shape[1], self.keyframe_stride, generator=g).to(x0.device)
        t = torch.randint(0, self.schedule.num_timesteps, (x0.shape[0],), generator=g).to(x0.device)
        x_t = self.schedule.q_sample(x0, t, torch.randn(x0.shape, generator=g).to(x0))
        losses = self.keyframe_loss(x0, self.denoise(x_t, t, x0, key_mask, pad), pad, key_mask)
        self.log_losses(self.eval_prefix, losses, x0.shape[0])

    # ------------------------------------------------------------------ sampling
    def sample_inbetween(
        self,
        keyframes: Tensor,
        key_mask: Tensor,
        lengths: Tensor | Sequence[int],
        **run: Any,
    ) -> Tensor:
        """Fill in the motion between keyframes (any frames; a goal pose is one late keyframe).

        Args:
            keyframes: ``(B, T, 263)`` normalised motion; only rows at ``key_mask`` are read.
            key_mask: ``(B, T)`` bool, True = keyframe.
            lengths: ``(B,)`` clip lengths.
            run: :meth:`~sceneadapt.stages.common.MotionDiffusionModule.run_sampler`'s keywords (steps,
                sampler, spacing, eta, seed, progress, autocast_dtype).
        Returns:
            ``(B, T, 263)`` normalised motion, zero past each length.
        """
        B, T = key_mask.shape
        lengths = check_lengths(lengths, B, self.max_frames, self.device)
        if keyframes.shape != (B, T, 263):
            raise InputError("keyframes", f"expected ({B}, {T}, 263) for a ({B}, {T}) key mask, got {tuple(keyframes.shape)}")
        if key_mask.dtype != torch.bool:
            raise InputError("key_mask", f"must be bool, got {key_mask.dtype}")
        keyframes, key_mask = keyframes.to(self.device), key_mask.to(self.device)
        if not bool(torch.isfinite(keyframes[key_mask]).all()):
            raise InputError("keyframes", "keyframe values contain NaN/inf")
        pad = lengths_to_pad_mask(lengths, T)
        keyframes = torch.where(key_mask[..., None], keyframes, torch.zeros_like(keyframes))
        cond = {"keyframes": keyframes, "key_mask": key_mask, "pad_mask": sampling_pad_mask(pad)}

        def model_fn(x, t, c):
            return self.denoise(x, t, c["keyframes"], c["key_mask"], c["pad_mask"])

        impute = Imputation(keyframes, key_mask) if self.keyframes_in_input else None
        return self.run_sampler(GuidedDenoiser(model_fn, Guidance.conditional()), (B, T, 263), cond, pad, impute=impute, **run)

    def predict_step(self, batch: dict, batch_idx: int) -> dict[str, Any]:
        x0 = batch["motion"]
        key_mask = batch.get("key_mask")
        if key_mask is None:
            g = torch.Generator().manual_seed(batch_idx)
            key_mask = sample_keyframe_mask(batch["lengths"].cpu(), x0.shape[1], self.keyframe_stride, generator=g).to(x0.device)
        x = self.sample_inbetween(x0, key_mask, batch["lengths"], steps=self.sample_steps, sampler=self.sampler,
                                  spacing=self.spacing, progress=False)
        return {"motion": x, "joints": self.to_joints(x), "key_mask": key_mask, "lengths": batch["lengths"]}

    @classmethod
    def from_adapter_file(cls, base_ckpt: str | Path, adapters: str | Path) -> "Inbetweening":
        """Rebuild from the portable pair (Stage 0 checkpoint, adapter file) instead of a Lightning checkpoint:
        the file's config is the stage's (``CaKeyConfig.from_dict(saved)``)."""
        from sceneadapt.adapters import read_adapter_config

        config = read_adapter_config(adapters)
        kinds = config["kinds"]
        if kinds not in (["cakey"], ["lora"]):
            raise InputError(adapters, f"holds adapters {kinds}; Stage 1 needs exactly one of cakey / lora")
        module = cls(str(base_ckpt), adapter=kinds[0], **{kinds[0]: config["configs"][kinds[0]]})
        module.load_adapter_weights(adapters)
        return module.eval()

    def load_adapter_weights(self, path: str | Path) -> None:
        """Replace the fresh adapters by those of an adapter file (signature-checked)."""
        self.handle.remove()
        self.handle = self.load_adapters(path)
