"""What every stage shares: the MDM backbone, the diffusion schedule, the normalisation statistics
carried in the checkpoint, the training loss, keyframe masks, and pickle-free checkpoint loading.

A stage checkpoint is self-describing: ``hyper_parameters`` rebuild the module, the ``mean``/``std``
buffers travel in the state dict, so generation needs no dataset on disk.
"""

from __future__ import annotations

import contextlib
import math
import os
from pathlib import Path
from typing import Any

import lightning as L
import torch
from torch import Tensor

from sceneadapt.backbones.mdm import MDM
from sceneadapt.diffusion import DiffusionSchedule, Parameterisation, check_sampler, sample_loop, x0_losses
from sceneadapt.errors import InputError
from sceneadapt.text.factory import text_encoder_dim

NFEATS = 263
MIN_LR_RATIO = 0.1  # where a cosine decay ends, as a fraction of lr (nanoGPT's choice)


def sample_keyframe_mask(lengths: Tensor, T: int, stride: int, generator: torch.Generator | None = None) -> Tensor:
    """The paper's training mask (Stage 1): one keyframe every ``stride`` frames with a random phase,
    and the first and last valid frames always keyframes (``m^0 = m^N = 1``).

    Args:
        lengths: ``(B,)`` valid lengths. T: padded length. stride: ``s_k`` (20 = one per second).
    Returns:
        ``(B, T)`` bool, never True past a sample's length.
    """
    if stride < 1:
        raise InputError("keyframe_stride", f"must be >= 1, got {stride}")
    B = lengths.shape[0]
    dev = lengths.device
    phase = torch.randint(0, stride, (B, 1), generator=generator, device="cpu").to(dev)
    frames = torch.arange(T, device=dev)[None, :]
    mask = ((frames - phase) % stride == 0) & (frames < lengths[:, None])
    mask[torch.arange(B, device=dev), 0] = True
    mask[torch.arange(B, device=dev), (lengths - 1).clamp(min=0)] = True
    return mask


def lengths_to_pad_mask(lengths: Tensor, T: int) -> Tensor:
    """``(B,)`` lengths -> ``(B, T)`` bool, True = padded."""
    return torch.arange(T, device=lengths.device)[None, :] >= lengths[:, None]


def sampling_pad_mask(pad_mask: Tensor) -> Tensor | None:
    """The ``(B, T)`` pad mask a sampling run hands the denoiser: ``None`` when no frame is padded
    (equal lengths), decided once per sample, so no step builds or applies an all-pass attention
    mask; the same outputs to float tolerance."""
    return pad_mask if bool(pad_mask.any()) else None


def check_lengths(lengths, batch: int, max_frames: int, device) -> Tensor:
    lengths = torch.as_tensor(lengths, dtype=torch.long, device=device).reshape(-1)
    if lengths.shape[0] != batch:
        raise InputError("sample", f"{lengths.shape[0]} lengths for a batch of {batch}")
    if int(lengths.min()) < 1 or int(lengths.max()) > max_frames:
        raise InputError("sample", f"lengths must be in [1, {max_frames}] frames, got {lengths.tolist()}")
    return lengths


class MotionDiffusionModule(L.LightningModule):
    """Base of the stage modules: owns ``backbone`` (MDM), ``schedule`` and the ``mean``/``std`` buffers.

    Subclasses implement ``training_step``; validation computes the same loss on the val split.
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
        parameterisation: str = "x0",
        sigma_data: float = 1.0,
    ):
        super().__init__()
        if lr_decay not in ("constant", "cosine"):
            raise InputError("lr_decay", f"must be 'constant' or 'cosine', got {lr_decay!r}")
        if lr_warmup_steps < 0:
            raise InputError("lr_warmup_steps", f"must be >= 0, got {lr_warmup_steps}")
        self.lr_warmup_steps, self.lr_decay = int(lr_warmup_steps), lr_decay
        self.text_encoder_name = text_encoder
        self.text_dim = text_encoder_dim(text_encoder)
        self.backbone = MDM(
            nfeats=NFEATS, text_dim=self.text_dim, latent_dim=latent_dim, num_layers=num_layers,
            num_heads=num_heads, ff_size=ff_size, dropout=dropout, cond_mask_prob=cond_mask_prob,
        )
        self.schedule = DiffusionSchedule(diffusion_steps, noise_schedule)
        # what the backbone outputs (x0 = MDM's; "edm" preconditioning), converted to x̂0 in predict_x0
        self.parameterisation = Parameterisation(parameterisation, self.schedule, sigma_data)
        self.abs_root, self.mask_frames = abs_root, mask_frames
        self.lambda_joints, self.lambda_vel = lambda_joints, lambda_vel
        self.lr, self.weight_decay = lr, weight_decay
        self.max_frames, self.fps = max_frames, fps
        # Normalisation statistics travel with the checkpoint (copied from the DataModule in setup).
        self.register_buffer("mean", torch.zeros(NFEATS))
        self.register_buffer("std", torch.ones(NFEATS))
        self._text_encoder = None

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
                                           "(to fine-tune on other data use sceneadapt.stages.FineTune: README, "
                                           "'Fine-tuning on other data')")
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
        """AdamW at ``lr`` (the paper's constant rate by default). ``lr_warmup_steps`` ramps it up
        linearly; ``lr_decay="cosine"`` takes it down to ``MIN_LR_RATIO * lr`` at ``trainer.max_steps``:
        short CPU runs (the demo recipes) converge much further with both than at a constant rate."""
        params = [p for p in self.parameters() if p.requires_grad]
        opt = torch.optim.AdamW(params, lr=self.lr, weight_decay=self.weight_decay)
        if self.lr_warmup_steps == 0 and self.lr_decay == "constant":
            return opt
        total = int(self.trainer.max_steps) if self._trainer is not None else -1
        if self.lr_decay == "cosine" and total <= 0:
            raise InputError("lr_decay", "'cosine' needs trainer.max_steps (the step the decay ends at)")
        warmup, decay = self.lr_warmup_steps, self.lr_decay

        def factor(step: int) -> float:
            f = min(1.0, (step + 1) / warmup) if warmup else 1.0
            if decay == "cosine":
                progress = min(1.0, step / total)
                f *= MIN_LR_RATIO + (1.0 - MIN_LR_RATIO) * 0.5 * (1.0 + math.cos(math.pi * progress))
            return f

        sched = torch.optim.lr_scheduler.LambdaLR(opt, factor)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}

    def run_sampler(self, denoise_fn, shape, cond, pad, *, steps=50, sampler="ddim", eta=0.0, impute=None, seed=None,
                    progress=True, autocast_dtype=None) -> Tensor:
        """Run ``sampler`` (ddim | ddpm | dpm++2m) with ``denoise_fn`` in eval mode, inside the adapters'
        static cache when the stage has adapters (what depends on neither x_t nor t is computed once
        per run); returns ``(B, T, 263)`` zeroed past ``pad``."""
        check_sampler(sampler, "sample")
        gen = torch.Generator(device=self.device).manual_seed(seed) if seed is not None else None
        kw = dict(cond=cond, steps=steps, impute=impute, generator=gen, device=self.device, progress=progress,
                  autocast_dtype=autocast_dtype)
        was_training = self.training
        self.eval()
        handle = getattr(self, "handle", None)
        try:
            run_t = self.schedule.respace(steps).timestep_map  # what the loop calls the denoiser with
            with handle.static_cache(timesteps=run_t) if handle is not None else contextlib.nullcontext():
                x = sample_loop(sampler, denoise_fn, shape, self.schedule, eta=eta, **kw)
        finally:
            self.train(was_training)
        return x.clone().masked_fill(pad[..., None], 0.0)

    # ------------------------------------------------------------------ checkpoints
    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint["sceneadapt_class"] = type(self).__name__  # what load_stage rebuilds

    @classmethod
    def _from_checkpoint(cls, hp: dict[str, Any], ckpt: dict[str, Any], path: Path) -> "MotionDiffusionModule":
        """Rebuild from hyperparameters and load the state strictly (``on_load_checkpoint`` first, so a
        stage can restore what it leaves out of its checkpoints)."""
        module = cls(**hp)
        sd = dict(ckpt["state_dict"])
        module.on_load_checkpoint({"state_dict": sd})
        missing, unexpected = module.load_state_dict(sd, strict=False)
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


def read_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Load a Lightning checkpoint without pickle; bad files raise :class:`InputError`."""
    from sceneadapt.io import load_torch_file

    path = Path(path)
    ckpt = load_torch_file(path)
    if not isinstance(ckpt, dict) or "state_dict" not in ckpt or "hyper_parameters" not in ckpt:
        raise InputError(path, "not a sceneadapt/Lightning checkpoint (no state_dict / hyper_parameters)")
    return ckpt


def write_checkpoint(module: MotionDiffusionModule, path: str | os.PathLike, **extra: Any) -> Path:
    """Write ``module`` as a checkpoint :func:`load_stage` reads, without a Trainer (imported weights,
    a fresh model); ``extra`` entries are stored beside the state. Atomic."""
    from sceneadapt.io import atomic_path

    ckpt = {"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams),
            "sceneadapt_class": type(module).__name__, **extra}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        torch.save(ckpt, tmp)
    return path


def load_stage(path: str | os.PathLike, expected: type | tuple[type, ...] | None = None, **overrides: Any):
    """Rebuild a stage module from its checkpoint (eval mode, CPU).

    ``expected`` restricts the class (e.g. ``TextToMotion``); a checkpoint of another stage or model
    class raises :class:`InputError` naming both.
    """
    from sceneadapt import stages

    ckpt = read_checkpoint(path)
    # LightningCLI records its own bookkeeping keys (``_class_path``, ``_instantiator``) in the hparams.
    hp = {k: v for k, v in ckpt["hyper_parameters"].items() if not k.startswith("_")}
    cls_name = ckpt.get("sceneadapt_class")
    cls = getattr(stages, str(cls_name), None) if cls_name else None
    if cls is None or not isinstance(cls, type) or not issubclass(cls, MotionDiffusionModule):
        raise InputError(path, f"checkpoint is of model class {cls_name!r}, not a sceneadapt stage")
    if expected is not None and not issubclass(cls, expected):
        names = expected.__name__ if isinstance(expected, type) else " or ".join(e.__name__ for e in expected)
        raise InputError(path, f"checkpoint holds a {cls.__name__}, expected {names}")
    if "text_encoder" in overrides:
        _check_text_width(path, ckpt, overrides["text_encoder"])
    hp.update(overrides)
    module = cls._from_checkpoint(hp, ckpt, Path(path))
    module.eval()
    return module


def use_text_encoder(module: MotionDiffusionModule, text_encoder: str) -> None:
    """Switch a loaded module's text encoder (built on first use) to one of the same width."""
    if text_encoder_dim(text_encoder) != module.text_dim:
        raise InputError(f"text_encoder={text_encoder}", f"gives {text_encoder_dim(text_encoder)}-d embeddings, "
                                                         f"the backbone takes {module.text_dim}-d")
    module.text_encoder_name, module._text_encoder = text_encoder, None


def _check_text_width(path, ckpt: dict[str, Any], text_encoder: str) -> None:
    """A text encoder given at load time must give the width the backbone's ``embed_text`` takes."""
    w = ckpt["state_dict"].get("backbone.embed_text.weight")
    if w is not None and text_encoder_dim(text_encoder) != w.shape[1]:
        raise InputError(path, f"text_encoder={text_encoder!r} gives {text_encoder_dim(text_encoder)}-d embeddings, "
                               f"this checkpoint's backbone takes {w.shape[1]}-d")
