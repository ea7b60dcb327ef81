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
rows alone (:meth:`Inbetweening.keyframe_loss`): keyframe rows are a few percent of the frames, so under the
plain loss keyframe fidelity comes late (the paper trains 200k steps); a short CPU run weights them up.

``keyframe_loss_t_weighting`` (default ``"uniform"``) can weight ``L_key`` per clip by EDM's
``λ(σ) = 1 / c_out(t)²`` (Karras et al. 2022, eq. 8): the sampled keyframes are the last steps' x̂0, which the
network moves by ``c_out · F`` only, so uniform weights in x̂0 weigh the output least where it decides the final
keyframes. With MDM's x0 output c_out ≡ 1 and both weightings are the same.

``rollout_prob`` (default 0: the paper's q_sample inputs) trains that share of each batch on the sampler's own
inputs (:meth:`Inbetweening.rollout_inputs`): training shows x_t drawn around the *true* clip, the sampler's x_t
hold its own earlier x̂0, whose keyframe error the network carries along. The remedy is the exposure-bias one
(scheduled sampling; Ning et al. 2023 for diffusion): build x_t as the sampler would, keep the target x0.
Measured in benchmarks/RESULTS.md ("Learning-rate schedule and the Stage 1 keyframe term"; "CaKey's keyframe
error along a sampling run, and `rollout_prob`").

MDM's imputation baseline needs no training: ``TextToMotion.sample(Conditions(text_emb=, keyframes=, key_mask=), lengths)``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Literal, Sequence

import torch
from torch import Tensor

from sceneadapt.adapters import CaKeyConfig, LoRAConfig, inject
from sceneadapt.datamodules.batch import lengths_to_pad_mask, sample_keyframe_mask, sampling_pad_mask
from sceneadapt.diffusion import Guidance, GuidedDenoiser, Imputation
from sceneadapt.diffusion.samplers import SamplingOptions
from sceneadapt.errors import InputError
from sceneadapt.stages.adapted import AdaptedStage
from sceneadapt.stages.common import Conditions, Denoising, MotionDiffusionModule, check_lengths


def stage1_keyframes(module: MotionDiffusionModule, conditions: Conditions,
                     lengths: Tensor | Sequence[int]) -> tuple[Tensor, Tensor, Tensor]:
    """A Stage 1 model's keyframe conditions, checked, on ``module``'s device: ``keyframes (B, T, 263)``, zero
    off the keys, ``key_mask (B, T)`` bool and the padding ``pad (B, T)`` of ``lengths``; no scene."""
    keyframes, key_mask = conditions.keyframes, conditions.key_mask
    if keyframes is None or key_mask is None:
        raise InputError("keyframes", "a Stage 1 (inbetweening) model needs keyframes and their key mask")
    if conditions.scene is not None:
        raise InputError("scene", "a Stage 1 model takes no scene: a scene needs a Stage 2 model (SceneCo adapters)")
    B, T = key_mask.shape
    lengths = check_lengths(lengths, B, module.max_frames, module.device)
    if keyframes.shape != (B, T, 263):
        raise InputError("keyframes", f"expected ({B}, {T}, 263) for a ({B}, {T}) key mask, got {tuple(keyframes.shape)}")
    if key_mask.dtype != torch.bool:
        raise InputError("key_mask", f"must be bool, got {key_mask.dtype}")
    keyframes, key_mask = keyframes.to(module.device), key_mask.to(module.device)
    if not bool(torch.isfinite(keyframes[key_mask]).all()):
        raise InputError("keyframes", "keyframe values contain NaN/inf")
    keyframes = torch.where(key_mask[..., None], keyframes, torch.zeros_like(keyframes))
    return keyframes, key_mask, lengths_to_pad_mask(lengths, T)


def predict_inbetween(module: MotionDiffusionModule, batch: dict, batch_idx: int,
                      draw_keys: Callable[[Tensor, int, torch.Generator], Tensor]) -> dict[str, Any]:
    """``predict_step`` of a Stage 1 model: the batch's clips inbetweened from their rows at ``batch["key_mask"]``,
    or, without one, at ``draw_keys(lengths, T, generator)`` seeded by ``batch_idx`` (the same every run)."""
    x0 = batch["motion"]
    key_mask = batch.get("key_mask")
    if key_mask is None:
        key_mask = draw_keys(batch["lengths"].cpu(), x0.shape[1], torch.Generator().manual_seed(batch_idx)).to(x0.device)
    x = module.sample(Conditions(keyframes=x0, key_mask=key_mask), batch["lengths"], module.default_sampling(progress=False))
    return {"motion": x, "joints": module.to_joints(x), "key_mask": key_mask, "lengths": batch["lengths"]}


class Inbetweening(AdaptedStage):
    """Args:
        base_ckpt: Stage 0 (:class:`~sceneadapt.stages.TextToMotion`) checkpoint.
        adapter: ``"cakey"`` or ``"lora"``: which of the two configs below is attached.
        cakey: the CaKey switches of Supplementary Table 7 (:class:`~sceneadapt.adapters.CaKeyConfig`).
        lora: the LoRA baseline's size (:class:`~sceneadapt.adapters.LoRAConfig`).
        keyframe_stride: ``s_k`` (paper: 20, one keyframe per second at 20 fps).
        keyframe_loss_weight: ``λ_key`` of the extra keyframe-row term (:meth:`keyframe_loss`; 0: the paper's loss).
        keyframe_loss_t_weighting: ``"uniform"`` (the Stage 0 loss's) or ``"edm"`` (``1 / c_out(t)²``,
            normalised to mean 1 over t) weights of ``L_key`` over the diffusion step (module docstring).
        rollout_prob: share of each training batch whose x_t is one DDIM step of the model's own from a
            noisier step (:meth:`rollout_inputs`; 0: the paper's q_sample inputs only).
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
        keyframe_loss_t_weighting: Literal["uniform", "edm"] = "uniform",
        rollout_prob: float = 0.0,
        **kwargs: Any,
    ):
        super().__init__(base_ckpt, **kwargs)
        if adapter not in ("cakey", "lora"):
            raise InputError("adapter", f"must be 'cakey' or 'lora', got {adapter!r}")
        self.adapter_kind, self.keyframe_stride = adapter, keyframe_stride
        if keyframe_loss_weight < 0:
            raise InputError("keyframe_loss_weight", f"must be >= 0, got {keyframe_loss_weight}")
        self.keyframe_loss_weight = float(keyframe_loss_weight)
        if not 0.0 <= rollout_prob <= 1.0:
            raise InputError("rollout_prob", f"must be in [0, 1], got {rollout_prob}")
        self.rollout_prob = float(rollout_prob)
        if keyframe_loss_t_weighting not in ("uniform", "edm"):
            raise InputError("keyframe_loss_t_weighting", f"must be 'uniform' or 'edm', got {keyframe_loss_t_weighting!r}")
        self.keyframe_loss_t_weighting = keyframe_loss_t_weighting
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
        if self.rollout_prob:
            x_t = self.rollout_inputs(x0, x_t, t, key_mask, pad)
        losses = self.keyframe_loss(x0, self.denoise(x_t, t, x0, key_mask, pad), pad, key_mask, t)
        self.log_losses("train", losses, x0.shape[0])
        return self.frame_weighted(losses["loss"], batch)

    def rollout_inputs(self, x0: Tensor, x_t: Tensor, t: Tensor, key_mask: Tensor, pad: Tensor,
                       generator: torch.Generator | None = None) -> Tensor:
        """``x_t (B, T, 263)`` with a ``rollout_prob`` share of the clips replaced by the sampler's input
        at ``t (B,)``: from ``x_s = q_sample(x0, s)`` at a noisier step ``s`` drawn uniformly in
        ``(t, T-1]``, the model's own x̂0 (no gradient, same keyframes) and one deterministic DDIM step
        ``x_t = √ᾱ_t x̂0 + √(1−ᾱ_t) ε̂``. The target stays ``x0`` (module docstring). Clips at the last
        step keep theirs; the others' q_sample'd ``x_t`` is discarded."""
        T = self.schedule.num_timesteps
        dev = x0.device
        pick = (torch.rand(t.shape, generator=generator, device="cpu").to(dev) < self.rollout_prob) & (t < T - 1)
        idx = pick.nonzero(as_tuple=True)[0]
        if idx.numel() == 0:
            return x_t
        ti = t[idx]
        si = ti + 1 + (torch.rand(ti.shape, generator=generator, device="cpu").to(dev) * (T - 1 - ti)).long()
        with torch.no_grad():
            x_s = self.schedule.q_sample(x0[idx], si)
            x0_hat = self.denoise(x_s, si, x0[idx], key_mask[idx], pad[idx])
            eps = self.schedule.eps_from_x0(x_s, si, x0_hat)
            n = x0.ndim
            rolled = (self.schedule.extract("sqrt_alphas_cumprod", ti, n) * x0_hat
                      + self.schedule.extract("sqrt_one_minus_alphas_cumprod", ti, n) * eps)
        return x_t.index_put((idx,), rolled.to(x_t.dtype))

    def keyframe_loss(self, x0: Tensor, x0_hat: Tensor, pad: Tensor, key_mask: Tensor,
                      t: Tensor | None = None) -> dict[str, Tensor]:
        """The Stage 0 loss plus ``λ_key · L_key``: over keyframe rows only, the feature L2 plus
        ``λ_joints`` times the joint-position L2 in metres² (logged unweighted as ``key_l2`` and
        ``key_joints``), each row weighted by :meth:`keyframe_t_weights` of its clip's ``t (B,)``.

        The joint term is there because the global root is 2 of 263 normalised channels but moves
        every joint: a feature L2 alone leaves the keyframes' root tens of centimetres off."""
        losses = self.loss(x0, x0_hat, pad)
        key = key_mask & ~pad
        if not bool(key.any()):
            losses["key_l2"] = losses["key_joints"] = x0.new_zeros(())
            return losses
        target, pred = x0[key], x0_hat[key]  # (N, 263)
        w = self.keyframe_t_weights(t)
        w = None if w is None else w[key.nonzero(as_tuple=True)[0]]  # (N,) the row's clip's weight
        l2 = ((pred - target) ** 2).mean(-1)  # (N,)
        losses["key_l2"] = l2.mean()
        key_loss = l2 if w is None else l2 * w
        if self.abs_root:  # a frame's joints depend on that frame alone
            j, j_hat = (self.to_joints(r[:, None])[:, 0] for r in (target, pred))  # (N, 22, 3)
            jl = ((j_hat - j) ** 2).sum(-1).mean(-1)  # (N,)
            losses["key_joints"] = jl.mean()
            key_loss = key_loss + self.lambda_joints * (jl if w is None else jl * w)
        else:  # relative root: positions integrate every earlier frame
            losses["key_joints"] = x0.new_zeros(())
        if self.keyframe_loss_weight:
            losses["loss"] = losses["loss"] + self.keyframe_loss_weight * key_loss.mean()
        return losses

    def keyframe_t_weights(self, t: Tensor | None) -> Tensor | None:
        """``(B,)`` weights of ``L_key`` at steps ``t (B,)``: None (all 1) under ``"uniform"``; under
        ``"edm"`` ``1 / c_out(t)²`` divided by its mean over the trained steps (module docstring); None
        for an x0-output base too (c_out ≡ 1)."""
        if self.keyframe_loss_t_weighting == "uniform" or t is None or self.parameterisation.kind == "x0":
            return None
        all_t = torch.arange(self.schedule.num_timesteps, device=t.device)
        inv = self.parameterisation.coefficient("c_out", all_t, 1).reciprocal().square()  # (T,)
        return inv[t] / inv.mean()

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        x0, pad = batch["motion"], batch["pad_mask"]
        g = torch.Generator().manual_seed(2000 + batch_idx)
        key_mask = sample_keyframe_mask(batch["lengths"].cpu(), x0.shape[1], self.keyframe_stride, generator=g).to(x0.device)
        t = torch.randint(0, self.schedule.num_timesteps, (x0.shape[0],), generator=g).to(x0.device)
        x_t = self.schedule.q_sample(x0, t, torch.randn(x0.shape, generator=g).to(x0))
        losses = self.keyframe_loss(x0, self.denoise(x_t, t, x0, key_mask, pad), pad, key_mask, t)
        self.log_losses(self.eval_prefix, losses, x0.shape[0])

    # ------------------------------------------------------------------ sampling
    def denoiser(self, conditions: Conditions, lengths: Tensor | Sequence[int], sampling: SamplingOptions) -> Denoising:
        """The motion between keyframes (any frames; a goal pose is one late keyframe), sampled conditionally
        with the null text (a text embedding is not read). ``conditions.keyframes (B, T, 263)``: only the
        rows at ``key_mask (B, T)`` are read; LoRA's also impose them on every x̂0 (CondMDI's input)."""
        keyframes, key_mask, pad = stage1_keyframes(self, conditions, lengths)
        cond = {"keyframes": keyframes, "key_mask": key_mask, "pad_mask": sampling_pad_mask(pad)}

        def model_fn(x, t, c):
            return self.denoise(x, t, c["keyframes"], c["key_mask"], c["pad_mask"])

        impute = Imputation(keyframes, key_mask) if self.keyframes_in_input else None
        return Denoising(GuidedDenoiser(model_fn, Guidance.conditional()), cond, pad, impute=impute,
                         keys=(keyframes, key_mask))

    def predict_step(self, batch: dict, batch_idx: int) -> dict[str, Any]:
        return predict_inbetween(self, batch, batch_idx,
                                 lambda lengths, T, g: sample_keyframe_mask(lengths, T, self.keyframe_stride, generator=g))

    @classmethod
    def from_adapter_file(cls, base_ckpt: str | Path, adapters: str | Path) -> "Inbetweening":
        """Rebuild from the portable pair (Stage 0 checkpoint, adapter file) instead of a Lightning checkpoint:
        the file's configs are the stage's (``CaKeyConfig.from_dict(saved)``, its sampling defaults)."""
        from sceneadapt.adapters import read_adapter_config

        config = read_adapter_config(adapters)
        kinds = config["kinds"]
        if kinds not in (["cakey"], ["lora"]):
            raise InputError(adapters, f"holds adapters {kinds}; Stage 1 needs exactly one of cakey / lora")
        module = cls(str(base_ckpt), adapter=kinds[0], **{kinds[0]: config["configs"][kinds[0]]},
                     sampling=cls.saved_sampling(adapters, config))
        module.load_adapter_weights(adapters)
        return module.eval()

    def load_adapter_weights(self, path: str | Path) -> None:
        """Replace the fresh adapters by those of an adapter file (signature-checked)."""
        self.handle.remove()
        self.handle = self.load_adapters(path)
