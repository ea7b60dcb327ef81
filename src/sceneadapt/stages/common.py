"""What every stage shares: the backbone, the diffusion schedule, the normalisation statistics carried
in the checkpoint, the training loss and the one sampling entry (:meth:`MotionDiffusionModule.sample`) (checkpoint I/O: :mod:`sceneadapt.stages.checkpoint`).
"""

from __future__ import annotations

import contextlib
import inspect
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import lightning as L
import torch
from torch import Tensor

from sceneadapt.backbones.mdm import MDMConfig
from sceneadapt.backbones.protocol import backbone_config, backbone_name, build_backbone
from sceneadapt.config import plain
from sceneadapt.diffusion import (
    DiffusionConfig,
    DiffusionSchedule,
    GuidedDenoiser,
    Imputation,
    KeyframeWarp,
    LossConfig,
    Parameterisation,
    SamplingConfig,
    StartAnchor,
    check_sampler,
    check_spacing,
    frame_weight,
    interval_timesteps,
    noise_source,
    sample_loop,
    x0_losses,
)
from sceneadapt.diffusion.samplers import SamplingOptions
from sceneadapt.errors import InputError
from sceneadapt.motion.warp import check_keyframe_warp
from sceneadapt.precision import RECORD_KEY, training_record
from sceneadapt.stages.optim import OptimConfig, configure_optimizers
from sceneadapt.text.factory import text_encoder_dim

NFEATS = 263


def check_lengths(lengths, batch: int, max_frames: int, device) -> Tensor:
    lengths = torch.as_tensor(lengths, dtype=torch.long, device=device).reshape(-1)
    if lengths.shape[0] != batch:
        raise InputError("sample", f"{lengths.shape[0]} lengths for a batch of {batch}")
    if int(lengths.min()) < 1 or int(lengths.max()) > max_frames:
        raise InputError("sample", f"lengths must be in [1, {max_frames}] frames, got {lengths.tolist()}")
    return lengths


@dataclass
class Conditions:
    """What a batch of samples is conditioned on; each stage reads the parts it was trained on.

    Attributes:
        text_emb: ``(B, D)`` text embeddings (:meth:`MotionDiffusionModule.encode_text`); an all-zero row
            is the null text, None the null text for every sample (Stage 1 always samples with it).
        keyframes: ``(B, T, 263)`` normalised features; only the rows at ``key_mask`` are read.
        key_mask: ``(B, T)`` bool, True = keyframe (inbetweening, Stage 0's imputation, a goal pose).
        scene: ``(B, 1, G, G, G)`` local occupancy grids in each clip's canonical frame
            (:meth:`MotionDiffusionModule.local_scene`; Stage 2 only).
    """

    text_emb: Tensor | None = None
    keyframes: Tensor | None = None
    key_mask: Tensor | None = None
    scene: Tensor | None = None


@dataclass
class Denoising:
    """What a stage's conditions became (:meth:`MotionDiffusionModule.denoiser`): the guided denoiser and its
    stacked conditions ``cond``, the padding ``pad (B, T)`` (True past each length), keyframes imposed on
    every x̂0 (``impute``), the keyframes the warp and the start anchor read (``keys``: values
    ``(B, T, 263)``, mask ``(B, T)``) and a context the whole run stays in."""

    denoiser: GuidedDenoiser
    cond: Any
    pad: Tensor
    impute: Imputation | None = None
    keys: tuple[Tensor, Tensor] | None = None
    context: contextlib.AbstractContextManager = field(default_factory=contextlib.nullcontext)


# every stage class by name, as a checkpoint's ``sceneadapt_class`` names it (filled as the classes are defined)
STAGES: dict[str, type["MotionDiffusionModule"]] = {}


class MotionDiffusionModule(L.LightningModule):
    """Base of the stage modules: owns ``backbone`` (MDM by default), ``schedule`` and the ``mean``/``std`` buffers.

    Each part has its config (a recipe sets ``model.init_args.backbone.latent_dim``, ``...optim.lr``):

    Args:
        text_encoder: the frozen text encoder's name (:func:`sceneadapt.text.build_text_encoder`).
        backbone: the network: MDM's fields (:class:`~sceneadapt.backbones.MDMConfig`), or any class meeting
            :mod:`sceneadapt.backbones.protocol` as ``{class_path, init_args}`` (docs/backbones.md).
        diffusion: schedule and parameterisation (:class:`~sceneadapt.diffusion.DiffusionConfig`).
        abs_root: global-root features (CondMDI's abs_3d; the data's). mask_frames: padded frames are
            masked out of attention. max_frames, fps: the longest clip and the frame rate.
        optim: optimiser and learning-rate schedule (:class:`~sceneadapt.stages.optim.OptimConfig`).
        losses: the loss's λs (:class:`~sceneadapt.diffusion.LossConfig`).
        sampling: ``predict_step``'s sampler, steps and guidance (:class:`~sceneadapt.diffusion.SamplingConfig`).

    Subclasses implement ``training_step`` and ``denoiser`` (how their conditions become the denoiser that
    :meth:`sample`, the one sampling entry, runs); validation computes the same loss on the val split. The
    hyperparameters saved are the concrete class's arguments, configs as plain dicts (:meth:`save_config`).
    """

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        STAGES[cls.__name__] = cls

    def __init__(
        self,
        text_encoder: str = "minilm",
        backbone: MDMConfig | dict[str, Any] = MDMConfig(),
        diffusion: DiffusionConfig = DiffusionConfig(),
        abs_root: bool = True,
        mask_frames: bool = True,
        max_frames: int = 196,
        fps: float = 20.0,
        optim: OptimConfig = OptimConfig(),
        losses: LossConfig = LossConfig(),
        sampling: SamplingConfig = SamplingConfig(),
    ):
        super().__init__()
        self.save_config()
        self.backbone_config = backbone_config(backbone, "backbone")
        self.diffusion_config = DiffusionConfig.coerce(diffusion, "diffusion")
        self.optim = OptimConfig.coerce(optim, "optim")
        self.losses = LossConfig.coerce(losses, "losses")
        self.sampling = SamplingConfig.coerce(sampling, "sampling")
        self.text_encoder_name = text_encoder
        self.text_dim = text_encoder_dim(text_encoder)
        self.backbone = build_backbone(self.backbone_config, nfeats=NFEATS, text_dim=self.text_dim)
        d = self.diffusion_config
        self.schedule = DiffusionSchedule(d.steps, d.noise_schedule)
        # what the backbone outputs (x0 = MDM's; "edm" preconditioning), converted to x̂0 in predict_x0
        self.parameterisation = Parameterisation(d.parameterisation, self.schedule, d.sigma_data)
        self.abs_root, self.mask_frames = abs_root, mask_frames
        self.lambda_joints, self.lambda_vel = self.losses.lambda_joints, self.losses.lambda_vel
        self.max_frames, self.fps = max_frames, fps
        sm = self.sampling
        self.guidance, self.scene_guidance, self.sample_steps, self.sampler = sm.w_t, sm.w_s, sm.steps, sm.sampler
        self.spacing, self.guidance_interval, self.keyframe_warp = sm.spacing, sm.guidance_interval, sm.keyframe_warp
        self.anchor_start = sm.anchor_start
        # Normalisation statistics travel with the checkpoint (copied from the DataModule in setup).
        self.register_buffer("mean", torch.zeros(NFEATS))
        self.register_buffer("std", torch.ones(NFEATS))
        self._text_encoder = None

    def save_config(self) -> None:
        """``hparams`` = the calling ``__init__``'s arguments and those of the subclasses' ``__init__``
        frames above it (Lightning's frame walk; under LightningCLI, the parsed recipe), with every config
        dataclass as a plain dict, so checkpoints load without pickle and rebuild with ``cls(**hp)``."""
        self.hparams.clear()  # Lightning merges into what an earlier call saved (the base class's)
        self.save_hyperparameters(frame=inspect.currentframe().f_back)
        hp = plain(dict(self.hparams))
        self.hparams.clear()
        self.save_hyperparameters(hp)

    # ------------------------------------------------------------------ data statistics, text
    def setup(self, stage: str) -> None:
        dm = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        hparams = getattr(dm, "hparams", None)
        data_encoder = hparams.get("text_encoder") if hasattr(hparams, "get") else None
        if data_encoder is not None and str(data_encoder).strip() != str(self.text_encoder_name).strip():
            # embeddings of another encoder mean nothing to this backbone, even at the same width
            raise InputError("data.text_encoder", f"{data_encoder!r} differs from the model's text encoder "
                                                  f"{self.text_encoder_name!r} (for Stage 1/2: its base checkpoint's)")
        norm = getattr(dm, "normalizer", None)
        if norm is None:
            return
        mean = torch.as_tensor(norm.mean, dtype=torch.float32)
        std = torch.as_tensor(norm.std, dtype=torch.float32)
        if bool((self.std != 1).any() or (self.mean != 0).any()) and not (
            torch.allclose(self.mean.cpu(), mean) and torch.allclose(self.std.cpu(), std)
        ):
            raise InputError("datamodule", "normalisation statistics differ from the ones this model was trained with "
                                           "(to fine-tune on other data use sceneadapt.training.FineTune: "
                                           "docs/usage.md, 'Fine-tuning on other data')")
        self.mean.copy_(mean)
        self.std.copy_(std)
        if getattr(dm, "abs_root", self.abs_root) != self.abs_root:
            raise InputError("datamodule", f"abs_root={dm.abs_root} but the model expects abs_root={self.abs_root}")

    @property
    def text_encoder(self):
        """The frozen text encoder, built on first use (training reads embeddings from the batch)."""
        if self._text_encoder is None:
            from sceneadapt.text import build_text_encoder

            self._text_encoder = build_text_encoder(self.text_encoder_name)
        return self._text_encoder

    def encode_text(self, texts: list[str]) -> Tensor:
        return self.text_encoder.encode(list(texts)).to(self.device, torch.float32)

    # ------------------------------------------------------------------ diffusion pieces
    def noisy(self, x0: Tensor) -> tuple[Tensor, Tensor]:
        """``(x_t, t)`` for a training batch: uniform timesteps, ``q_sample`` (forward process)."""
        t = self.schedule.sample_timesteps(x0.shape[0], device=x0.device)
        return self.schedule.q_sample(x0, t), t

    def predict_x0(self, x_t: Tensor, t: Tensor, text_emb: Tensor, pad_mask: Tensor | None = None,
                   uncond: bool | Tensor = False) -> Tensor:
        """``x̂0 (B, T, 263)``: one backbone call on ``x_t (B, T, 263)``, ``t (B,)``, its output converted
        by the module's parameterisation (the only place the backbone is called as a denoiser, so
        losses, guidance, samplers and adapters all see x̂0). ``pad_mask`` goes to the backbone as is."""
        return self.parameterisation.x0(
            lambda x: self.backbone(x, t, text_emb, pad_mask=pad_mask, uncond=uncond), x_t, t)

    def loss(self, x0: Tensor, x0_hat: Tensor, pad_mask: Tensor | None) -> dict[str, Tensor]:
        """L = L_t2m + λ_joints L_joints + λ_vel L_vel (Supplementary eq. "final loss")."""
        return x0_losses(
            x0, x0_hat, pad_mask, mean=self.mean, std=self.std, abs_root=self.abs_root,
            lambda_joints=self.lambda_joints, lambda_vel=self.lambda_vel,
        )

    @staticmethod
    def frame_weighted(loss: Tensor, batch: dict) -> Tensor:
        """A training batch's loss weighed by its frames when its clips were grouped by length
        (``batch["loss_frames"]``, :func:`~sceneadapt.diffusion.frame_weight`); else as it is."""
        if "loss_frames" not in batch:
            return loss
        return loss * frame_weight(~batch["pad_mask"], batch["loss_frames"])

    def backbone_pad_mask(self, pad_mask: Tensor) -> Tensor | None:
        return pad_mask if self.mask_frames else None

    @property
    def eval_prefix(self) -> str:
        """``"test"`` under ``sceneadapt test`` (``test_step`` is the validation step), else ``"val"``."""
        trainer = self._trainer
        return "test" if trainer is not None and trainer.testing else "val"

    def test_step(self, batch: dict, batch_idx: int) -> None:
        return self.validation_step(batch, batch_idx)

    def log_losses(self, prefix: str, losses: dict[str, Tensor], batch_size: int) -> None:
        for k, v in losses.items():
            self.log(f"{prefix}/{k}", v, prog_bar=(k == "loss"), batch_size=batch_size, sync_dist=prefix != "train")

    def configure_optimizers(self):
        """AdamW over the trainable parameters at ``optim`` (:class:`~sceneadapt.stages.optim.OptimConfig`)."""
        total = int(self.trainer.max_steps) if self._trainer is not None else -1
        return configure_optimizers((p for p in self.parameters() if p.requires_grad), self.optim, total)

    # ------------------------------------------------------------------ sampling
    def default_sampling(self, **changes: Any) -> SamplingOptions:
        """The module's ``sampling`` config as run options (``predict_step``'s), with ``changes``."""
        return SamplingOptions(steps=self.sample_steps, sampler=self.sampler, spacing=self.spacing,
                               guidance_interval=self.guidance_interval, keyframe_warp=self.keyframe_warp,
                               **changes)

    def sample(self, conditions: Conditions, lengths: Tensor | Sequence[int],
               sampling: SamplingOptions | None = None) -> Tensor:
        """Normalised motion ``(B, T, 263)``, zero past each of ``lengths (B,)``, for ``conditions``.

        How the conditions become the denoiser is the stage's (:meth:`denoiser`); the run is the same for
        every stage: ``sampling.sampler`` over ``sampling.steps`` timesteps placed by ``sampling.spacing``
        in eval mode, inside the adapters' static cache when the stage has adapters (what depends on
        neither x_t nor t is computed once per run), with the guidance interval, the keyframe warp and the
        start anchor of ``sampling`` (:class:`~sceneadapt.diffusion.SamplingOptions`; None: its defaults); with
        ``sampling.grad`` autograd stays on, so the sample is differentiable in ``sampling.noise`` (noise optimisation).
        """
        run = SamplingOptions() if sampling is None else sampling
        if run.grad:  # conditions made under inference mode (the text encoder's) cannot enter autograd as they are
            conditions = Conditions(**{k: None if v is None else v.clone() for k, v in vars(conditions).items()})
        plan = self.denoiser(conditions, lengths, run)
        check_sampler(run.sampler, "sample")
        check_spacing(run.spacing, "sample")
        check_keyframe_warp(run.keyframe_warp, "sample")
        keys = plan.keys
        warp = None if run.keyframe_warp == "none" or keys is None else KeyframeWarp(keys[0], keys[1], run.keyframe_warp)
        if (self.anchor_start if run.anchor_start is None else run.anchor_start) and self.abs_root:
            keyed = None if keys is None else keys[1][:, 0] if keys[1].ndim == 2 else keys[1][:, 0].any(-1)
            warp = StartAnchor(self.mean, self.std, None if keyed is None else ~keyed.to(self.device), warp)
        shape = (*plan.pad.shape, NFEATS)
        kw = dict(cond=plan.cond, steps=run.steps, spacing=run.spacing, impute=plan.impute, warp=warp, noise=run.noise,
                  generator=noise_source(run.seed, self.device), device=self.device, progress=run.progress,
                  autocast_dtype=run.autocast_dtype, grad=run.grad)
        was_training = self.training
        self.eval()
        handle = getattr(self, "handle", None)
        try:
            run_t = self.schedule.respace(run.steps, run.spacing).timestep_map  # what the loop calls the denoiser with
            if run.guidance_interval is not None:
                plan.denoiser.guided_timesteps = frozenset(
                    interval_timesteps(self.schedule.alphas_cumprod, run_t.tolist(), run.guidance_interval))
            with plan.context, handle.static_cache(timesteps=run_t) if handle is not None else contextlib.nullcontext():
                x = sample_loop(run.sampler, plan.denoiser, shape, self.schedule, eta=run.eta, **kw)
        finally:
            self.train(was_training)
        return x.clone().masked_fill(plan.pad[..., None], 0.0)

    def denoiser(self, conditions: Conditions, lengths: Tensor | Sequence[int], sampling: SamplingOptions) -> Denoising:
        """How ``conditions`` become this stage's denoiser for :meth:`sample` (each stage's own)."""
        raise NotImplementedError(f"{type(self).__name__} does not sample")

    def conditions_batch(self, conditions: Conditions, lengths: Tensor | Sequence[int]) -> tuple[Tensor, Tensor]:
        """``(text_emb (B, D) float32, lengths (B,))`` on the module's device: the batch is the conditions'
        (lengths checked against it); no text embedding is the null text (zeros) for every sample."""
        c = conditions
        given = [v for v in (c.text_emb, c.key_mask, c.keyframes, c.scene) if v is not None]
        B = given[0].shape[0] if given else torch.as_tensor(lengths).reshape(-1).shape[0]
        lengths = check_lengths(lengths, B, self.max_frames, self.device)
        text = torch.zeros(B, self.text_dim) if c.text_emb is None else c.text_emb
        return text.to(self.device, torch.float32), lengths

    def local_scene(self, sdf: Any, start: Sequence[float]) -> Tensor:
        """The ``(1, 1, G, G, G)`` grid a scene-aware stage reads around ``start`` = (x, z, heading)."""
        raise InputError("scene", f"{type(self).__name__} takes no scene: a scene needs a Stage 2 model (SceneCo adapters)")

    # ------------------------------------------------------------------ checkpoints
    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint["sceneadapt_class"] = type(self).__name__  # what load_stage rebuilds
        checkpoint["sceneadapt_backbone"] = backbone_name(self.backbone_config)  # the class hyper_parameters rebuild
        if (trained_in := training_record(self._trainer)) is not None:  # read back by the evaluation's report
            checkpoint[RECORD_KEY] = trained_in

    @classmethod
    def _from_checkpoint(cls, hp: dict[str, Any], ckpt: dict[str, Any], path: Path) -> "MotionDiffusionModule":
        """Rebuild from hyperparameters and load the state strictly (``on_load_checkpoint`` first, so a
        stage can restore what it leaves out of its checkpoints)."""
        module = cls(**hp)
        sd = dict(ckpt["state_dict"])
        module.on_load_checkpoint({"state_dict": sd})
        try:
            missing, unexpected = module.load_state_dict(sd, strict=False)
        except RuntimeError as e:  # a tensor of another shape (the same class at another size)
            raise InputError(path, f"state dict does not fit {cls.__name__} ({str(e).splitlines()[-1].strip()})") from None
        if missing or unexpected:
            raise InputError(path, f"state dict does not match {cls.__name__}: missing {missing[:5]}, unexpected {unexpected[:5]}")
        return module

    # ------------------------------------------------------------------ denormalised outputs
    def to_joints(self, x: Tensor) -> Tensor:
        """Normalised features ``(B, T, 263)`` -> joints ``(B, T, 22, 3)`` in the clip's canonical frame."""
        from sceneadapt.motion import joints_from_features

        return joints_from_features(x * self.std + self.mean, abs_root=self.abs_root)

    def denormalize(self, x: Tensor) -> Tensor:
        return x * self.std + self.mean


