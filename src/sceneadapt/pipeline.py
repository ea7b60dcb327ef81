"""``SceneAdaptPipeline``: text (and a scene) in, :class:`Motion` out, for notebooks and scripts.

    from sceneadapt import SceneAdaptPipeline

    pipe = SceneAdaptPipeline.from_checkpoints("stage0.ckpt", adapters="stage2.safetensors")
    motion = pipe("a person walks to the sofa", scene="room.glb", start=(0.5, -1.0, 1.57), seconds=6,
                  w_t=2.5, w_s=0.5, seed=0)
    motion.joints            # (T, 22, 3), metres, Y up; in the scene's frame when a scene is given
    motion.to_glb("walk.glb")

The diffusers habit (``Pipeline.from_pretrained(...)(prompt)``) over the same code ``sceneadapt generate``
runs (:func:`sceneadapt.commands.generate.sample_motion`), so both give the same samples for the same
seed. It sits on top of the stages and the exporters, beside ``cli.py``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from sceneadapt.errors import InputError


@dataclass
class Motion:
    """One generated motion.

    Attributes:
        joints: ``(T, 22, 3)`` float32 joint positions (world frame of ``scene`` when there is one).
        features: ``(T, 263)`` de-normalised features in the clip's canonical frame (global root when
            the model is the paper's, relative root for an imported MDM: see ``abs_root``).
        text, seed, fps: what it was drawn from. scene: the scene file it was placed in, if any.
    """

    joints: np.ndarray
    features: np.ndarray
    text: str
    seed: int | None
    fps: float = 20.0
    abs_root: bool = True
    scene: str | None = None
    z_up: bool = False
    grids: tuple[Any, Any] | None = field(default=None, repr=False)  # the scene's (OccupancyGrid, SDFGrid)

    @property
    def seconds(self) -> float:
        return len(self.joints) / self.fps

    def to_bvh(self, path: str | os.PathLike, **kwargs: Any) -> Path:
        """BVH of the joints (:func:`sceneadapt.export.to_bvh`)."""
        from sceneadapt.export import to_bvh

        return to_bvh(self.joints, path, fps=self.fps, **kwargs)

    def to_glb(self, path: str | os.PathLike, with_scene: bool = True, **kwargs: Any) -> Path:
        """glTF binary: the animated skeleton, with the scene mesh when there is one."""
        from sceneadapt.export import to_glb
        from sceneadapt.scene.files import read_scene_file

        scene = read_scene_file(Path(self.scene), self.z_up) if with_scene and self.scene is not None else None
        return to_glb(self.joints, path, scene=scene, fps=self.fps, **kwargs)

    def to_video(self, path: str | os.PathLike, **kwargs: Any) -> Path:
        """MP4 or GIF (by suffix) following the root; in a scene, its footprint and the colliding joints in red."""
        from sceneadapt.export import colliding_joints, to_video

        kwargs.setdefault("title", self.text[:40])
        if self.grids is not None:
            kwargs.setdefault("colliding", colliding_joints(self.joints, self.grids[1]))
        return to_video(self.joints, path, scene=None if self.grids is None else self.grids[0], fps=self.fps, **kwargs)


class SceneAdaptPipeline:
    """A loaded model (Stage 0, or Stage 0 + a Stage 1/2 adapter file) that draws :class:`Motion`."""

    def __init__(self, model: Any, device: str = "cpu"):
        self.model = model.to(device).eval()
        self.device = device
        self._scenes: dict[tuple[str, bool], Any] = {}

    @classmethod
    def from_checkpoints(cls, stage0: str | os.PathLike, adapters: str | os.PathLike | None = None, *,
                         text_encoder: str | None = None, device: str = "cpu") -> "SceneAdaptPipeline":
        """Load ``stage0`` (a TextToMotion checkpoint, e.g. from ``fit`` or ``import-mdm``) and, optionally,
        the adapter file of Stage 1 (CaKey) or Stage 2 (CaKey + SceneCo + scene encoder)."""
        from sceneadapt.pipeline import build_model

        return cls(build_model(stage0, adapters, text_encoder=text_encoder), device=device)

    def _scene(self, scene: str | os.PathLike, z_up: bool):
        key = (str(Path(scene).resolve()), z_up)
        if key not in self._scenes:  # voxelising a room takes seconds: once per pipeline
            from sceneadapt.scene.files import scene_grids

            self._scenes[key] = scene_grids(scene, z_up=z_up)
        return self._scenes[key]

    def __call__(
        self,
        text: str,
        scene: str | os.PathLike | None = None,
        start: Sequence[float] | None = None,
        seconds: float = 6.0,
        w_t: float | None = None,
        w_s: float | None = None,
        seed: int | None = 0,
        *,
        steps: int | None = None,
        guidance_interval: tuple[float, float] | None | str = "model",
        sampler: str = "dpm++2m",
        spacing: str = "uniform",
        precision: str = "auto",
        z_up: bool = False,
        progress: bool = False,
    ) -> Motion:
        """One motion for ``text``.

        Args:
            text: the caption. scene: a mesh (``.obj/.ply/.glb/.off``) or a TRUMANS occupancy grid
                (``.npy``); needs a Stage 2 adapter file. start: ``(x, z, heading)`` in the scene
                (metres, metres, radians; 0 faces +Z); default the origin.
            seconds: length (at most the model's trained maximum). w_t, w_s: text and scene guidance
                weights (paper's dual CFG; default the model's ``sampling.w_t`` / ``w_s``, 2.5 / 0.5 unless its
                recipe says otherwise). seed: the same seed gives the same motion.
            guidance_interval: ``(σ_lo, σ_hi)``: guidance only at the steps whose σ lies there; ``"model"``
                (default) the model's ``sampling.guidance_interval``, as ``sceneadapt generate``; ``None`` every step.
            steps: respaced sampling steps (default the model's ``sample_steps``, at most its diffusion
                steps). sampler: ``dpm++2m`` (as ``sceneadapt generate``), ``ddim`` or ``ddpm``. spacing: where
                the steps lie (``uniform``, MDM's; ``quadratic`` | ``logsnr`` | ``karras``, docs/sampling.md).
            precision: ``auto`` (bf16 only where the machine has it natively), ``fp32`` or ``bf16``.
            z_up: the scene mesh is Z-up.
        """
        from sceneadapt.pipeline import check_frames, sample_motion
        from sceneadapt.precision import resolve_precision
        from sceneadapt.stages import SceneAware

        if not isinstance(text, str) or not text.strip():
            raise InputError("text", "empty caption (describe the motion)")
        grids = sdf = None
        if scene is not None:
            if not isinstance(self.model, SceneAware):
                raise InputError(scene, "a scene needs a Stage 2 model (from_checkpoints(..., adapters=<stage 2 file>))")
            grids = self._scene(scene, z_up)
            sdf = grids[1]
        if start is not None and len(start) != 3:
            raise InputError("start", f"expected (x, z, heading), got {start!r}")
        start = tuple(float(v) for v in (start or (0.0, 0.0, 0.0)))
        frames = check_frames(self.model, seconds)
        if steps is None:
            steps = min(int(getattr(self.model, "sample_steps", 50)), self.model.schedule.num_timesteps)
        with torch.no_grad():
            feats, joints = sample_motion(self.model, text.strip(), frames, 1, sdf=sdf, start=start, w_t=w_t, w_s=w_s,
                                          steps=steps, sampler=sampler, spacing=spacing, seed=seed, progress=progress,
                                          guidance_interval=guidance_interval,
                                          autocast_dtype=resolve_precision(precision, self.model.device))
        return Motion(joints=joints[0].numpy().astype(np.float32), features=feats[0].numpy().astype(np.float32),
                      text=text.strip(), seed=seed, fps=float(self.model.fps), abs_root=bool(self.model.abs_root),
                      scene=None if scene is None else str(scene), z_up=z_up, grids=grids)


def build_model(ckpt: str | Path, adapters: str | Path | None = None, *, text_encoder: str | None = None,
                scene: bool = False):
    """The model a Stage 0 checkpoint (plus a Stage 1/2 adapter file) describes, in eval mode.

    ``text_encoder`` replaces the checkpoint's (same width), e.g. the CLIP folder of an imported MDM.
    """
    from sceneadapt.stages import Inbetweening, SceneAware, load_stage
    from sceneadapt.stages.checkpoint import read_checkpoint, use_text_encoder

    if adapters is None:
        return load_stage(ckpt) if text_encoder is None else load_stage(ckpt, text_encoder=text_encoder)
    from sceneadapt.adapters import read_adapter_config

    kinds = read_adapter_config(adapters)["kinds"]
    hp = read_checkpoint(ckpt)["hyper_parameters"]
    if "base_ckpt" in hp:
        raise InputError(ckpt, "with --adapters, --ckpt must be the Stage 0 checkpoint the adapters were trained on")
    if "sceneco" in kinds:
        model = SceneAware.from_adapter_file(ckpt, adapters)
    elif scene:
        raise InputError(adapters, f"holds only {kinds}: a scene needs a Stage 2 adapter file (with SceneCo)")
    else:
        model = Inbetweening.from_adapter_file(ckpt, adapters)
    if text_encoder is not None:
        use_text_encoder(model, text_encoder)
    return model


def model_guidance(model, w_t: float | None, w_s: float | None, guidance_interval: tuple[float, float] | None | str
                   ) -> tuple[float, float, list[float] | None]:
    """``(w_t, w_s, guidance_interval)`` with the unset ones taken from ``model``'s sampling config: ``None``
    weights are its ``sampling.w_t`` / ``w_s``, the interval ``"model"`` its ``sampling.guidance_interval``
    (``None``: guidance at every step)."""
    interval = model.guidance_interval if isinstance(guidance_interval, str) and guidance_interval == "model" else guidance_interval
    return (float(model.guidance if w_t is None else w_t), float(model.scene_guidance if w_s is None else w_s),
            None if interval is None else [float(v) for v in interval])


def check_frames(model, seconds: float) -> int:
    """``seconds`` -> frames at the model's rate; beyond its trained maximum is an error, never a clamp."""
    frames = int(round(seconds * model.fps))
    if frames < 1 or frames > model.max_frames:
        raise InputError("--seconds", f"{seconds} s = {frames} frames; this model generates 1..{model.max_frames} "
                                      f"frames ({model.max_frames / model.fps:.1f} s at {model.fps:g} fps)")
    return frames


def sample_motion(model, text: str, frames: int, num: int, *, sdf=None, start=(0.0, 0.0, 0.0),
                  keys: dict[str, torch.Tensor] | None = None, w_t: float | None = None, w_s: float | None = None,
                  steps: int = 50, sampler: str = "ddim", spacing: str = "uniform", seed: int | None = 0, progress: bool = True,
                  guidance_interval: tuple[float, float] | None | str = "model", keyframe_warp: str = "none",
                  autocast_dtype: torch.dtype | None = None, anchor_start: bool | None = None
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """``num`` samples of one caption from any stage's model.

    Returns de-normalised features ``(num, frames, 263)`` (canonical frame) and joints
    ``(num, frames, 22, 3)`` (the scene's world frame, placed at ``start`` = (x, z, heading), when
    ``sdf`` is given). ``keys`` (``keyframes``/``key_mask``) make it inbetweening (Stage 1),
    imputation (Stage 0) or a goal pose (Stage 2); ``keyframe_warp`` (none | root | all) warps x̂0 through them.
    ``anchor_start`` (None: the model's ``sampling.anchor_start``) starts every sample at ``start``.
    ``w_t`` / ``w_s`` ``None`` and ``guidance_interval`` ``"model"`` are the model's sampling config's
    (:func:`model_guidance`); an interval ``None`` guides every step.
    """
    from sceneadapt.stages import Inbetweening, SceneAware, TextToMotion

    w_t, w_s, interval = model_guidance(model, w_t, w_s, guidance_interval)
    emb = model.encode_text([text] * num)
    lengths = [frames] * num
    common = dict(steps=steps, sampler=sampler, spacing=spacing, seed=seed, progress=progress, autocast_dtype=autocast_dtype,
                  guidance_interval=None if interval is None else tuple(interval), keyframe_warp=keyframe_warp,
                  anchor_start=anchor_start)
    if isinstance(model, SceneAware):
        local = None
        if sdf is not None:  # the grid the model's scene encoder was trained on (extent, occupancy rule)
            local = model.grid_spec.grid(sdf, torch.tensor([start[0], start[1]]), torch.tensor(start[2]))[None, None]
            local = local.repeat(num, 1, 1, 1, 1)
        x = model.sample_scene(emb, lengths, local, w_t=w_t, w_s=w_s, **(keys or {}), **common)
    elif isinstance(model, TextToMotion):  # with keyframes: MDM's imputation baseline
        x = model.sample_from_embeddings(emb, lengths, guidance=w_t, **(keys or {}), **common)
    elif keys is not None and isinstance(model, Inbetweening):
        x = model.sample_inbetween(keys["keyframes"], keys["key_mask"], lengths, **common)
    else:
        raise InputError("--keyframes", "a Stage 1 (inbetweening) model needs keyframes")
    feats = model.denormalize(x).cpu()
    joints = model.to_joints(x).cpu()
    if sdf is not None:
        from sceneadapt.scene import to_world

        joints = to_world(joints.double(), torch.tensor([start[0], start[1]], dtype=torch.float64), torch.tensor(start[2], dtype=torch.float64)).float()
    return feats, joints
