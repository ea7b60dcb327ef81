"""Stage 0: ``TextToMotion``, MDM trained on text–motion pairs (paper "Motion Diffusion Model";
Supplementary 8.A losses), sampled with text classifier-free guidance.

It is also the base the adaptation stages load (``base_ckpt``) and MDM's imputation inbetweening
baseline (``sample(..., keyframes=..., key_mask=..., impute=True)``).
"""

from __future__ import annotations

from typing import Any, Sequence

import torch
from torch import Tensor

from sceneadapt.diffusion import Guidance, GuidedDenoiser, Imputation, check_sampler, stack_conditions
from sceneadapt.errors import InputError
from sceneadapt.stages.common import MotionDiffusionModule, check_lengths, lengths_to_pad_mask, sampling_pad_mask


class TextToMotion(MotionDiffusionModule):
    """MDM + cosine-schedule x0 diffusion on (global-root) HumanML3D features.

    Hyperparameters are MDM's (docs/facts.md §2.1) unless a recipe says otherwise; see
    :class:`~sceneadapt.stages.common.MotionDiffusionModule` for the shared ones.

    Args:
        guidance: w_t used by ``predict_step`` and validation samples (MDM's ``guidance_param`` 2.5).
        sample_steps: respaced steps of ``sampler`` for predict/validation sampling.
        sampler: ``predict_step``'s sampler: ddim | ddpm | dpm++2m.
        parameterisation, sigma_data: what the backbone outputs (``"x0"``: MDM's and the paper's, the
            default, and what MDM weights expect; ``"edm"``: c_skip/c_out/c_in preconditioning, see
            :mod:`sceneadapt.diffusion.parameterisation`). Saved in the checkpoint's hyperparameters.
    """

    def __init__(
        self,
        text_encoder: str = "minilm",
        latent_dim: int = 512,
        num_layers: int = 8,
        num_heads: int = 4,
        ff_size: int = 1024,
        dropout: float = 0.1,
        cond_mask_prob: float = 0.1,
        diffusion_steps: int = 1000,
        noise_schedule: str = "cosine",
        abs_root: bool = True,
        mask_frames: bool = True,
        lambda_joints: float = 1.0,
        lambda_vel: float = 100.0,
        lr: float = 1e-4,
        weight_decay: float = 0.0,
        max_frames: int = 196,
        fps: float = 20.0,
        lr_warmup_steps: int = 0,
        lr_decay: str = "constant",
        guidance: float = 2.5,
        sample_steps: int = 50,
        parameterisation: str = "x0",
        sigma_data: float = 1.0,
        sampler: str = "ddim",
    ):
        super().__init__(
            text_encoder=text_encoder, latent_dim=latent_dim, num_layers=num_layers, num_heads=num_heads,
            ff_size=ff_size, dropout=dropout, cond_mask_prob=cond_mask_prob, diffusion_steps=diffusion_steps,
            noise_schedule=noise_schedule, abs_root=abs_root, mask_frames=mask_frames, lambda_joints=lambda_joints,
            lambda_vel=lambda_vel, lr=lr, weight_decay=weight_decay, max_frames=max_frames, fps=fps,
            lr_warmup_steps=lr_warmup_steps, lr_decay=lr_decay, parameterisation=parameterisation, sigma_data=sigma_data,
        )
        self.save_hyperparameters()
        self.guidance, self.sample_steps = guidance, sample_steps
        self.sampler = check_sampler(sampler, "sampler")

    # ------------------------------------------------------------------ training
    def training_step(self, batch: dict, batch_idx: int) -> Tensor:
        x0, pad = batch["motion"], batch["pad_mask"]
        x_t, t = self.noisy(x0)
        x0_hat = self.predict_x0(x_t, t, batch["text_emb"], pad_mask=self.backbone_pad_mask(pad))
        losses = self.loss(x0, x0_hat, pad)
        self.log_losses("train", losses, x0.shape[0])
        return losses["loss"]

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
        x = self.sample_from_embeddings(batch["text_emb"][:n], batch["lengths"][:n], steps=10, progress=False, seed=0)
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

    def sample_from_embeddings(
        self,
        text_emb: Tensor,
        lengths: Tensor | Sequence[int],
        *,
        guidance: float | None = None,
        steps: int | None = 50,
        sampler: str = "ddim",
        eta: float = 0.0,
        keyframes: Tensor | None = None,
        key_mask: Tensor | None = None,
        seed: int | None = None,
        progress: bool = True,
        autocast_dtype: torch.dtype | None = None,
    ) -> Tensor:
        """Generate normalised motion ``(B, T, 263)`` (zeros past each length) for ``text_emb (B, D)``.

        ``guidance`` is w_t (None: the module's; 1 = plain conditional; an all-zero ``text_emb`` row
        samples unconditionally). ``keyframes``/``key_mask`` impose frames by imputation (MDM's
        inbetweening baseline, docs/facts.md §2.3).
        """
        B = text_emb.shape[0]
        lengths = check_lengths(lengths, B, self.max_frames, self.device)
        T = int(lengths.max())
        pad = lengths_to_pad_mask(lengths, T)
        w = self.guidance if guidance is None else guidance
        text_emb = text_emb.to(self.device, torch.float32)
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
        impute = None
        if keyframes is not None or key_mask is not None:
            if keyframes is None or key_mask is None:
                raise InputError("sample", "imputation needs both keyframes and key_mask")
            impute = Imputation(keyframes[:, :T].to(self.device), key_mask[:, :T].to(self.device))
        return self.run_sampler(GuidedDenoiser(self._model_fn, g), (B, T, 263), cond, pad, steps=steps, sampler=sampler,
                                 eta=eta, impute=impute, seed=seed, progress=progress, autocast_dtype=autocast_dtype)

    def sample(self, texts: Sequence[str], lengths: Tensor | Sequence[int], **kwargs: Any) -> Tensor:
        """:meth:`sample_from_embeddings` for caption strings (encoded by the module's text encoder)."""
        return self.sample_from_embeddings(self.encode_text(list(texts)), lengths, **kwargs)

    def predict_step(self, batch: dict, batch_idx: int) -> dict[str, Any]:
        x = self.sample_from_embeddings(batch["text_emb"], batch["lengths"], steps=self.sample_steps, sampler=self.sampler, progress=False)
        return {"motion": x, "joints": self.to_joints(x), "lengths": batch["lengths"], "text": batch.get("text")}
