"""The common part of the two adaptation stages: a frozen Stage 0 base with adapters on it.

- The base (backbone weights and normalisation statistics) comes from ``base_ckpt``, a Stage 0
  checkpoint; its architecture hyperparameters (``backbone``, ``diffusion``, ...) are read from there,
  never repeated in a recipe; a recipe sets only the stage's own parts (``optim``, ``losses``, the adapters').
- The backbone is frozen *and kept in eval mode* (no dropout, no MDM text dropout): the adapters
  learn against the same function they will meet at sampling time, and the stage decides the null
  text / null scene itself.
- Lightning checkpoints hold only the trainable state (the adapters, the scene encoder, the
  statistics); ``base_ckpt`` rebuilds the rest. Next to them, ``adapters-last.safetensors`` (+ its
  ``adapter_config.json``) is the portable result of the stage.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from torch import Tensor

from sceneadapt.diffusion import LossConfig, SamplingConfig
from sceneadapt.errors import InputError
from sceneadapt.precision import training_record
from sceneadapt.stages.checkpoint import base_hparams
from sceneadapt.stages.common import MotionDiffusionModule
from sceneadapt.stages.optim import OptimConfig

# Stage 0 hyperparameters that define the backbone, the schedule and the feature space.
BASE_KEYS = ("text_encoder", "backbone", "diffusion", "abs_root", "mask_frames", "max_frames", "fps")


class AdaptedStage(MotionDiffusionModule):
    """Base of :class:`Inbetweening` and :class:`SceneAware`; ``self.handle`` holds the adapters.

    Args:
        base_ckpt: the Stage 0 checkpoint (backbone, schedule, statistics: :data:`BASE_KEYS` are its).
        optim, losses, sampling: this stage's train loop and sampling, as in
            :class:`~sceneadapt.stages.common.MotionDiffusionModule`.
    """

    def __init__(self, base_ckpt: str, optim: OptimConfig = OptimConfig(), losses: LossConfig = LossConfig(),
                 sampling: SamplingConfig = SamplingConfig()):
        ckpt, hp = base_hparams(base_ckpt)
        super().__init__(**{k: hp[k] for k in BASE_KEYS if k in hp}, optim=optim, losses=losses, sampling=sampling)
        self.save_config()  # this stage's arguments (base_ckpt, its adapters' configs, ...), not the base's
        base = {k[len("backbone."):]: v for k, v in ckpt["state_dict"].items() if k.startswith("backbone.")}
        try:
            self.backbone.load_state_dict(base, strict=True)
        except RuntimeError as e:
            raise InputError(base_ckpt, f"backbone weights do not fit ({str(e).splitlines()[0]})") from None
        for name in ("mean", "std"):
            if name not in ckpt["state_dict"]:
                raise InputError(base_ckpt, f"checkpoint lacks the normalisation buffer {name!r}")
            getattr(self, name).copy_(ckpt["state_dict"][name])
        self.backbone.requires_grad_(False)
        self.backbone.eval()
        self.base_checkpoint = str(base_ckpt)  # recorded (by hash) in the adapter files this stage writes
        self.handle = None  # set by the subclass (an AdapterHandle, a child module)

    def train(self, mode: bool = True):
        super().train(mode)
        self.backbone.eval()  # frozen base: always its inference behaviour (module docstring)
        return self

    # ------------------------------------------------------------------ denoiser with adapters
    def adapted_call(self, x_t: Tensor, t: Tensor, text_emb: Tensor, uncond: Tensor | bool, pad_mask: Tensor,
                     **conditions: Any) -> Tensor:
        """One backbone call with the adapters' per-call conditions (keyframes, key_mask, scene, ...).
        When an adapter reads the frames' positions (SceneCo's ``query_position="root"``), the context's
        ``root_xz (B, T, 2)`` is :meth:`root_xz` of this call's ``x_t`` unless given."""
        root_xz = conditions.pop("root_xz", None)
        if root_xz is None and self.reads_root:
            root_xz = self.root_xz(x_t)
        with self.handle.conditions(t=t, pad_mask=pad_mask, **conditions) as ctx:
            ctx.root_xz = root_xz
            return self.predict_x0(x_t, t, text_emb, pad_mask=self.backbone_pad_mask(pad_mask), uncond=uncond)

    @property
    def reads_root(self) -> bool:
        """Whether the adapters take each frame's root position (SceneCo with ``query_position="root"``)."""
        cfg = self.handle.configs.get("sceneco") if self.handle is not None else None
        return getattr(cfg, "query_position", "none") == "root"

    def root_xz(self, x_t: Tensor) -> Tensor:
        """``(B, T, 263)`` normalised global-root ("abs-root") features -> ``(B, T, 2)`` root (x, z) in metres
        in the canonical frame: channels 1, 2 denormalised by the stage's ``mean``/``std`` (of a noisy
        sample: its noisy root, which is all the denoiser knows of where a frame is)."""
        if not self.abs_root:
            raise InputError("sceneco.query_position", "'root' reads the root position from global-root features; "
                                                       "this base has abs_root=False (root velocities)")
        return x_t[..., 1:3] * self.std[1:3].to(x_t) + self.mean[1:3].to(x_t)

    # ------------------------------------------------------------------ checkpoints
    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        super().on_save_checkpoint(checkpoint)
        checkpoint["state_dict"] = {k: v for k, v in checkpoint["state_dict"].items() if not k.startswith("backbone.")}
        trainer = self._trainer
        if trainer is not None and trainer.is_global_zero and trainer.checkpoint_callback is not None:
            dirpath = trainer.checkpoint_callback.dirpath
            if dirpath:
                self.save_adapter_file(Path(dirpath) / "adapters-last.safetensors")

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        # The frozen base is not in the checkpoint (it comes from base_ckpt): put it back for a strict load.
        sd = checkpoint["state_dict"]
        for k, v in self.state_dict().items():
            if k.startswith("backbone."):
                sd.setdefault(k, v)

    def save_adapter_file(self, path: str | Path) -> Path:
        from sceneadapt.adapters import save_adapters

        base = self.base_checkpoint if Path(self.base_checkpoint).is_file() else None
        training = {"stage": type(self).__name__}
        if getattr(self, "keyframe_stride", None) is not None:
            training["keyframe_stride"] = int(self.keyframe_stride)
        if getattr(self, "scene_text", False):  # trained on text-scene-motion triplets: how it samples
            training["scene_text"] = True
        if (trained_in := training_record(self._trainer)) is not None:  # the precision it was trained in
            training["precision"] = trained_in
        return save_adapters(self.handle, path, base_checkpoint=base, denoiser=self.parameterisation.signature(),
                             training=training, sampling=self.sampling.to_dict())

    @staticmethod
    def saved_sampling(path: str | Path, config: dict[str, Any]) -> SamplingConfig:
        """The sampling defaults an adapter file's ``config`` records (its stage's recipe: guidance weights,
        interval, sampler); a file written before they were recorded gives :class:`SamplingConfig`'s."""
        return SamplingConfig.coerce(config.get("sampling"), f"{path}: sampling")

    def load_adapters(self, path: str | Path):
        """The adapters of an adapter file on this stage's backbone, refusing a file trained on a base
        of another shape or another parameterisation (and warning on another base checkpoint); returns
        the new handle."""
        from sceneadapt.adapters import load_adapters

        return load_adapters(self.backbone, path, self.backbone.backbone_spec(), base_checkpoint=self.base_checkpoint,
                             denoiser=self.parameterisation.signature())
