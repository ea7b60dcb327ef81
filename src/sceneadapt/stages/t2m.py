"""Stage 0: ``TextToMotion``, MDM trained on text–motion pairs (paper "Motion Diffusion Model";
Supplementary 8.A losses), sampled with text classifier-free guidance.

It is also the base the adaptation stages load (``base_ckpt``) and MDM's imputation inbetweening
baseline (``sample(Conditions(text_emb=..., keyframes=..., key_mask=...), lengths)``).
"""

from __future__ import annotations

from typing import Any, Sequence

import torch
from torch import Tensor

from sceneadapt.datamodules.batch import lengths_to_pad_mask, sampling_pad_mask
from sceneadapt.diffusion import Guidance, GuidedDenoiser, Imputation, stack_conditions
from sceneadapt.diffusion.samplers import SamplingOptions
from sceneadapt.errors import InputError
from sceneadapt.stages.common import Conditions, Denoising, MotionDiffusionModule


class TextToMotion(MotionDiffusionModule):
    """MDM + cosine-schedule x0 diffusion on (global-root) HumanML3D features.

    Its arguments are :class:`~sceneadapt.stages.common.MotionDiffusionModule`'s, one config per part
    (``backbone``, ``diffusion``, ``optim``, ``losses``, ``sampling``); MDM's values (docs/facts.md §2.1)
    unless a recipe says otherwise. ``sampling.w_t`` is the guidance ``predict_step`` and validation
    samples use (MDM's ``guidance_param`` 2.5); ``diffusion.parameterisation`` is saved in the
    checkpoint's hyperparameters, so every stage built on this one converts its output alike.
    """

    # ------------------------------------------------------------------ training
    def training_step(self, batch: dict, batch_idx: int) -> Tensor:
        x0, pad = batch["motion"], batch["pad_mask"]
        x_t, t = self.noisy(x0)
        x0_hat = self.predict_x0(x_t, t, batch["text_emb"], pad_mask=self.backbone_pad_mask(pad))
        losses = self.loss(x0, x0_hat, pad)
        self.log_losses("train", losses, x0.shape[0])
        return self.frame_weighted(losses["loss"], batch)

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        x0, pad = batch["motion"], batch["pad_mask"]
        g = torch.Generator(device="cpu").manual_seed(1000 + batch_idx)  # same noise every epoch
        t = torch.randint(0, self.schedule.num_timesteps, (x0.shape[0],), generator=g).to(x0.device)
        noise = torch.randn(x0.shape, generator=g).to(x0)
        x0_hat = self.predict_x0(self.schedule.q_sample(x0, t, noise), t, batch["text_emb"], pad_mask=self.backbone_pad_mask(pad))
        self.log_losses(self.eval_prefix, self.loss(x0, x0_hat, pad), x0.shape[0])
        if batch_idx == 0:
            self._log_sample_stats(batch)

    def _log_sample_stats(self, batch: dict) -> None:
        """A few fast statistics of real samples (4 clips, 10 steps): root travel and joint speed."""
        n = min(4, batch["motion"].shape[0])
        x = self.sample(Conditions(text_emb=batch["text_emb"][:n]), batch["lengths"][:n],
                        SamplingOptions(steps=10, progress=False, seed=0))
        pad = lengths_to_pad_mask(batch["lengths"][:n], x.shape[1])
        j = self.to_joints(x)
        valid = (~pad).float()
        speed = (j[:, 1:] - j[:, :-1]).norm(dim=-1).mean(-1) * self.fps  # (n, T-1) m/s
        self.log(f"{self.eval_prefix}/sample_joint_speed", (speed * valid[:, 1:]).sum() / valid[:, 1:].sum().clamp(min=1), batch_size=n, sync_dist=True)
        last = (batch["lengths"][:n] - 1).clamp(min=0)
        travel = (j[torch.arange(n), last, 0, :][:, [0, 2]] - j[:, 0, 0, [0, 2]]).norm(dim=-1).mean()
        self.log(f"{self.eval_prefix}/sample_root_travel", travel, batch_size=n, sync_dist=True)

    # ------------------------------------------------------------------ sampling
    def _model_fn(self, x: Tensor, t: Tensor, c: dict) -> Tensor:
        return self.predict_x0(x, t, c["text_emb"], pad_mask=c["pad_mask"], uncond=c["uncond"])

    def denoiser(self, conditions: Conditions, lengths: Tensor | Sequence[int], sampling: SamplingOptions) -> Denoising:
        """Text classifier-free guidance at ``sampling.w_t`` (None: the module's; 1: the conditional term alone;
        an all-zero text row samples unconditionally). Keyframes, if given, are imposed on every x̂0 by
        imputation (MDM's inbetweening baseline, docs/facts.md §2.3)."""
        if conditions.scene is not None:
            raise InputError("scene", "a Stage 0 model takes no scene: a scene needs a Stage 2 model (SceneCo adapters)")
        text_emb, lengths = self.conditions_batch(conditions, lengths)
        B, T = text_emb.shape[0], int(lengths.max())
        pad = lengths_to_pad_mask(lengths, T)
        w = self.guidance if sampling.w_t is None else sampling.w_t
        null = text_emb.abs().sum(-1) == 0
        mp = self.backbone_pad_mask(sampling_pad_mask(pad))
        if w == 1.0:
            g = Guidance.conditional()
            cond = {"text_emb": text_emb, "pad_mask": mp, "uncond": null}
        else:
            g = Guidance.text(w)
            ones = torch.ones(B, dtype=torch.bool, device=self.device)
            cond = stack_conditions([
                {"text_emb": text_emb, "pad_mask": mp, "uncond": ones},  # D(∅)
                {"text_emb": text_emb, "pad_mask": mp, "uncond": null},  # D(T)
            ])
        keyframes, key_mask = conditions.keyframes, conditions.key_mask
        if keyframes is None and key_mask is None:
            return Denoising(GuidedDenoiser(self._model_fn, g), cond, pad)
        if keyframes is None or key_mask is None:
            raise InputError("sample", "imputation needs both keyframes and key_mask")
        impute = Imputation(keyframes[:, :T].to(self.device), key_mask[:, :T].to(self.device))
        return Denoising(GuidedDenoiser(self._model_fn, g), cond, pad, impute=impute, keys=(impute.values, impute.mask))

    def predict_step(self, batch: dict, batch_idx: int) -> dict[str, Any]:
        x = self.sample(Conditions(text_emb=batch["text_emb"]), batch["lengths"], self.default_sampling(progress=False))
        return {"motion": x, "joints": self.to_joints(x), "lengths": batch["lengths"], "text": batch.get("text")}
