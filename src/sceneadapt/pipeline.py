"""``SceneAdaptPipeline``: text (and a scene) in, :class:`Motion` out, for notebooks and scripts.

    from sceneadapt import SceneAdaptPipeline

    pipe = SceneAdaptPipeline.from_checkpoints("stage0.ckpt", adapters="stage2.safetensors")
    motion = pipe("a person walks to the sofa", scene="room.glb", start=(0.5, -1.0, 1.57), seconds=6,
                  w_t=2.5, w_s=0.5, seed=0)
    motion.joints            # (T, 22, 3), metres, Y up; in the scene's frame when a scene is given
    motion.to_glb("walk.glb")
    print(motion)            # Motion(text='a person walks to the sofa', frames=120, seconds=6.0, seed=0, scene='room.glb')

    walks = pipe("a person walks", num=3, seed=10)          # three Motions, seeds 10, 11, 12
    between = SceneAdaptPipeline.from_checkpoints("stage0.ckpt", adapters="stage1.safetensors")(
        "", keyframes=poses, key_frames=[0, 60, -1], seconds=5)  # poses: joints (3, 22, 3) or features (3, 263)

The diffusers habit (``Pipeline.from_pretrained(...)(prompt)``) over the same code ``sceneadapt generate``
runs (:func:`sample_motion`, the stage's one sampling entry ``sample``), so both give the same samples for
the same seed: sample ``i`` of a call with ``seed=k`` has its own noise stream seeded ``k + i``, so
``seed=k + i, num=1`` draws it again. It sits on top of the stages and the exporters.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from sceneadapt.diffusion.noise_opt import NoiseOptConfig, optimise_stage_noise, scene_criterion
from sceneadapt.diffusion.sampler_quality import SamplingChoice, resolve_sampling
from sceneadapt.diffusion.samplers import SamplingOptions
from sceneadapt.errors import InputError
from sceneadapt.stages.common import Conditions

MAX_KEYFRAME_REACH = 1000.0  # metres from the origin: any room, any walk; beyond it the file is not metres


@dataclass(repr=False)
class Motion:
    """One generated motion (printed as its text, frames, seconds, seed and scene, never its arrays).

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
    noise_opt_log: list[dict] | None = field(default=None, repr=False)  # per-iteration losses of a DNO run (its own)

    @property
    def seconds(self) -> float:
        return len(self.joints) / self.fps

    def __repr__(self) -> str:
        return (f"Motion(text={self.text!r}, frames={len(self.joints)}, seconds={self.seconds:g}, seed={self.seed}, "
                f"scene={self.scene!r})")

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
        num: int | None = None,
        keyframes: np.ndarray | torch.Tensor | None = None,
        key_frames: Sequence[int] | None = None,
        keyframe_warp: str = "none",
        steps: int | str | None = "auto",
        guidance_interval: tuple[float, float] | None | str = "model",
        sampler: str | None = None,
        spacing: str | None = None,
        sampling: str = "auto",
        quality_table: str | os.PathLike | None = None,
        precision: str = "auto",
        z_up: bool = False,
        progress: bool = False,
        optimise_noise: NoiseOptConfig | None = None,
        goal: Sequence[float] | None = None,
    ) -> Motion | list[Motion]:
        """One motion for ``text`` (``num`` given: a list of ``num`` motions).

        Args:
            text: the caption ("" for a Stage 1 model, which reads keyframes only). scene: a mesh
                (``.obj/.ply/.glb/.off``) or a TRUMANS occupancy grid (``.npy``); needs a Stage 2 adapter file.
                start: ``(x, z, heading)`` in the scene (metres, metres, radians; 0 faces +Z); default the origin.
            seconds: length (at most the model's trained maximum). w_t, w_s: text and scene guidance
                weights (paper's dual CFG; default the model's ``sampling.w_t`` / ``w_s``, 2.5 / 0.5 unless its
                recipe says otherwise). seed: sample ``i`` draws its noise from its own stream seeded
                ``seed + i`` (``seed=k + i, num=1`` gives it again; None: the global RNG).
            num: how many motions (a list); None: one motion, returned as it is.
            keyframes: ``K`` poses to pass through: joints ``(K, 22, 3)`` (metres, Y up, read as a clip in
                this order) or de-normalised features ``(K, 263)`` in the model's representation (a
                :attr:`Motion.features` row). key_frames: the ``K`` output frames they go to (negative: from
                the end); default the first ``K``. Inbetweening (Stage 1), imputation (Stage 0) or a goal
                pose (Stage 2). keyframe_warp: none | root | all: every x̂0 warped through them (docs/sampling.md).
            guidance_interval: ``(σ_lo, σ_hi)``: guidance only at the steps whose σ lies there; ``"model"``
                (default) the model's ``sampling.guidance_interval``, as ``sceneadapt generate``; ``None`` every step.
            steps: respaced sampling steps (at most the model's diffusion steps), or ``"auto"`` (default): the
                fewest the sampler quality table says match the paper's DDIM 50 for ``sampler`` / ``spacing``, as
                ``sceneadapt generate``. sampler: ``dpm++2m``, ``ddim`` or ``ddpm``; spacing: where the steps lie
                (``uniform``, MDM's; ``quadratic`` | ``logsnr`` | ``karras``, docs/sampling.md); None: the table's.
            sampling: ``"auto"`` (the above) or ``"paper"``: the paper's sampling, DDIM at 50 uniform steps with
                guidance at every step (then give none of steps, sampler, spacing, guidance_interval).
            quality_table: a sampler quality table file instead of the packaged one
                (:mod:`sceneadapt.diffusion.sampler_quality`).
            precision: ``auto`` (bf16 only where the machine has it natively), ``fp32`` or ``bf16``.
            z_up: the scene mesh is Z-up.
            optimise_noise: diffusion noise optimisation (DNO, :mod:`sceneadapt.diffusion.noise_opt`) on any
                stage's model: the starting noise optimised against the scene's penetration (and ``goal``, the
                world ``(x, z)`` the final root should reach, with ``goal_weight``); each Motion carries its
                ``noise_opt_log``. A Stage 0 or Stage 1 model takes the scene as the loss only.
        """
        from sceneadapt.precision import resolve_precision

        if not isinstance(text, str) or (not text.strip() and keyframes is None):
            raise InputError("text", "empty caption (describe the motion, or give keyframes= to a Stage 1 model)")
        count = 1 if num is None else int(num)
        if count < 1:
            raise InputError("num", f"must be >= 1, got {num}")
        grids = sdf = None
        if scene is not None:
            from sceneadapt.stages import SceneAware

            if not isinstance(self.model, SceneAware) and optimise_noise is None:  # before voxelising the room
                raise InputError(scene, "a scene needs a Stage 2 model (from_checkpoints(..., adapters=<stage 2 file>))")
            grids = self._scene(scene, z_up)
            sdf = grids[1]
        if start is not None and len(start) != 3:
            raise InputError("start", f"expected (x, z, heading), got {start!r}")
        start = tuple(float(v) for v in (start or (0.0, 0.0, 0.0)))
        frames = check_frames(self.model, seconds, "seconds")
        keys = None
        if keyframes is not None:
            keys = keyframe_conditions(self.model, pose_features(self.model, keyframes, "keyframes"),
                                       key_frames, frames, count)
        setting = pipeline_sampling(self.model, sampling, steps, sampler, spacing, quality_table)
        if sampling == "paper":
            if not (isinstance(guidance_interval, str) and guidance_interval == "model"):
                raise InputError("sampling", "'paper' guides at every step: give it or guidance_interval, not both")
            guidance_interval = None
        w_t, w_s, interval = model_guidance(self.model, w_t, w_s, guidance_interval)
        seeds = sample_seeds(seed, count)
        run = SamplingOptions(steps=setting.steps, sampler=setting.sampler, spacing=setting.spacing, w_t=w_t, w_s=w_s,
                              guidance_interval=None if interval is None else tuple(interval), keyframe_warp=keyframe_warp,
                              seed=seeds, progress=progress, autocast_dtype=resolve_precision(precision, self.model.device, "precision"))
        logs = [None] * count
        if optimise_noise is not None:
            feats, joints, log = optimised_motion(self.model, text.strip(), frames, count, run, optimise_noise, sdf=sdf,
                                                  start=start, keys=keys, goal=goal, progress=progress)
            logs = [[{k: v[i] if isinstance(v, list) else v for k, v in e.items()} for e in log] for i in range(count)]
        else:
            with torch.no_grad():
                feats, joints = sample_motion(self.model, text.strip(), frames, count, run, sdf=sdf, start=start, keys=keys)
        motions = [Motion(joints=j.numpy().astype(np.float32), features=f.numpy().astype(np.float32), text=text.strip(),
                          seed=None if seeds is None else seeds[i], fps=float(self.model.fps),
                          abs_root=bool(self.model.abs_root), scene=None if scene is None else str(scene), z_up=z_up,
                          grids=grids, noise_opt_log=logs[i]) for i, (f, j) in enumerate(zip(feats, joints))]
        return motions[0] if num is None else motions


PIPELINE_OPTIONS = {"steps": "steps", "sampler": "sampler", "spacing": "spacing", "paper": "sampling"}


def pipeline_sampling(model, sampling: str, steps: int | str | None, sampler: str | None, spacing: str | None,
                      quality_table: str | os.PathLike | None = None) -> SamplingChoice:
    """The setting a pipeline call samples ``model`` with (:func:`~sceneadapt.diffusion.sampler_quality.resolve_sampling`:
    ``sampling`` ``"auto"`` or ``"paper"``), checked against its schedule; a fault names the argument."""
    if sampling not in ("auto", "paper"):
        raise InputError("sampling", f"must be 'auto' or 'paper', got {sampling!r}")
    return resolve_sampling(steps, sampler, spacing, paper=sampling == "paper", table=quality_table,
                            num_timesteps=model.schedule.num_timesteps, options=PIPELINE_OPTIONS)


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
    if any(k in kinds for k in SceneAware.scene_kinds):
        model = SceneAware.from_adapter_file(ckpt, adapters)
    elif scene:
        raise InputError(adapters, f"holds only {kinds}: a scene needs a Stage 2 adapter file (with SceneCo or ControlNet)")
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


def check_frames(model, seconds: float, option: str = "--seconds") -> int:
    """``seconds`` -> frames at the model's rate; beyond its trained maximum is an error (naming ``option``),
    never a clamp."""
    frames = int(round(seconds * model.fps))
    if frames < 1 or frames > model.max_frames:
        raise InputError(option, f"{seconds} s = {frames} frames; this model generates 1..{model.max_frames} "
                                 f"frames ({model.max_frames / model.fps:.1f} s at {model.fps:g} fps)")
    return frames


def sample_seeds(seed: int | None, num: int) -> list[int] | None:
    """Sample ``i``'s noise seed ``seed + i`` (each its own stream, :class:`~sceneadapt.diffusion.SampleNoise`,
    so one sample is drawn again alone by its seed); None: the global RNG."""
    return None if seed is None else [int(seed) + i for i in range(num)]


def joint_features(model, joints: np.ndarray, where: str | os.PathLike) -> np.ndarray:
    """Joints ``(T, 22, 3)`` (metres, Y up) -> de-normalised features ``(T-1, 263)`` in ``model``'s
    representation (HumanML3D's pipeline, then the global root when the model has it)."""
    from sceneadapt.motion import features_from_joints, to_abs_root

    reach = float(np.abs(joints).max()) if joints.size else 0.0
    if reach > MAX_KEYFRAME_REACH:  # finite but absurd (a unit or scale slip): features would overflow
        raise InputError(where, f"a joint lies {reach:.3g} m from the origin; keyframes are joints in metres "
                                f"(at most {MAX_KEYFRAME_REACH:g} m away)")
    feats = features_from_joints(np.asarray(joints, np.float32), where=where)
    return to_abs_root(feats) if model.abs_root else feats


def pose_features(model, poses: np.ndarray | torch.Tensor, where: str = "keyframes") -> np.ndarray:
    """``K`` keyframe poses -> de-normalised features ``(K, 263)``: joints ``(K, 22, 3)`` are read as a clip
    (its last pose held one frame, so every pose has its features), features ``(K, 263)`` are taken as they are."""
    poses = np.asarray(poses.detach().cpu() if isinstance(poses, torch.Tensor) else poses, dtype=np.float32)
    joints = poses.ndim == 3 and poses.shape[1:] == (22, 3)
    if not len(poses) or not (joints or (poses.ndim == 2 and poses.shape[1] == 263)):
        raise InputError(where, f"expected joints (K, 22, 3) or features (K, 263), got shape {poses.shape}")
    if not np.isfinite(poses).all():
        raise InputError(where, "holds NaN or inf")
    return joint_features(model, np.concatenate([poses, poses[-1:]]), where) if joints else poses


def keyframe_conditions(model, poses: np.ndarray, indices: Sequence[int] | None, frames: int, num: int,
                        where: str = "key_frames") -> dict[str, torch.Tensor]:
    """The ``keyframes (num, frames, 263)`` (normalised, zero off the keys) and ``key_mask (num, frames)`` that
    put the de-normalised ``poses (K, 263)`` at output frames ``indices`` (negative: from the end; None: 0..K-1)."""
    idx = list(range(len(poses))) if indices is None else [int(i) for i in indices]
    if len(idx) != len(poses):
        raise InputError(where, f"{len(idx)} frame indices for {len(poses)} keyframe poses")
    idx = [i + frames if i < 0 else i for i in idx]
    if any(i < 0 or i >= frames for i in idx) or len(set(idx)) != len(idx):
        raise InputError(where, f"frame indices must be distinct and within the {frames} frames sampled, got {list(indices or idx)}")
    values = torch.zeros(1, frames, 263)
    values[0, idx] = torch.from_numpy(np.asarray(poses, np.float32))
    values = (values - model.mean.cpu()) / model.std.cpu()
    mask = torch.zeros(1, frames, dtype=torch.bool)
    mask[0, idx] = True
    values = values.masked_fill(~mask[..., None], 0.0)
    return {"keyframes": values.repeat(num, 1, 1).to(model.device), "key_mask": mask.repeat(num, 1).to(model.device)}


def sample_motion(model, text: str, frames: int, num: int, sampling: SamplingOptions, *, sdf=None,
                  start: Sequence[float] = (0.0, 0.0, 0.0), keys: dict[str, torch.Tensor] | None = None
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """``num`` samples of one caption from any stage's model (its :meth:`~sceneadapt.stages.common.MotionDiffusionModule.sample`).

    Returns de-normalised features ``(num, frames, 263)`` (canonical frame) and joints
    ``(num, frames, 22, 3)`` (the scene's world frame, placed at ``start`` = (x, z, heading), when
    ``sdf`` is given). ``keys`` (``keyframes``/``key_mask``, :func:`keyframe_conditions`) make it
    inbetweening (Stage 1), imputation (Stage 0) or a goal pose (Stage 2).
    """
    conditions = _conditions(model, text, num, sdf, start, keys)
    return _placed(model, model.sample(conditions, [frames] * num, sampling), sdf, start)


def optimised_motion(model, text: str, frames: int, num: int, sampling: SamplingOptions, config: NoiseOptConfig, *,
                     sdf=None, start: Sequence[float] = (0.0, 0.0, 0.0), keys: dict[str, torch.Tensor] | None = None,
                     goal: Sequence[float] | None = None, progress: bool = True
                     ) -> tuple[torch.Tensor, torch.Tensor, list[dict]]:
    """:func:`sample_motion` by diffusion noise optimisation (:func:`~sceneadapt.diffusion.noise_opt.optimise_stage_noise`)
    against ``sdf``'s penetration at ``start`` and, given, the world ``goal (x, z)``: features, joints and the
    per-iteration log (each term a list over the ``num`` samples). A scene-aware model also reads the local grid."""
    from sceneadapt.stages import SceneAware

    if sdf is None and (goal is None or config.goal_weight <= 0):
        raise InputError("optimise_noise", "has nothing to optimise towards: give a scene, or a goal with goal_weight > 0")
    if goal is not None and len(goal) != 2:
        raise InputError("goal", f"expected the world (x, z) of the final root, got {goal!r}")
    # a scene-aware model also reads the local grid; the others meet the scene through the loss alone
    conditions = _conditions(model, text, num, sdf if isinstance(model, SceneAware) else None, start, keys)
    lengths = torch.full((num,), frames, dtype=torch.long)
    goals = None if goal is None else torch.tensor([list(goal)] * num, dtype=torch.float32)
    criterion = scene_criterion(model, None if sdf is None else [sdf] * num, torch.tensor([list(start)] * num), lengths,
                                config, goals)
    result = optimise_stage_noise(model, conditions, lengths, sampling, config, criterion, progress)
    return (*_placed(model, result.x, sdf, start), result.log)


def _conditions(model, text: str, num: int, sdf, start: Sequence[float], keys: dict[str, torch.Tensor] | None
                ) -> Conditions:
    """``num`` copies of one caption's conditions: its embedding, the local grid of ``sdf`` at ``start`` (none without
    ``sdf``; a model that reads no scene refuses one) and the keyframes ``keys``."""
    local = None if sdf is None else model.local_scene(sdf, start).repeat(num, 1, 1, 1, 1)
    return Conditions(text_emb=model.encode_text([text] * num), scene=local, **(keys or {}))


def _placed(model, x: torch.Tensor, sdf, start: Sequence[float]) -> tuple[torch.Tensor, torch.Tensor]:
    """De-normalised features and joints of samples ``x`` (joints in the scene's frame at ``start`` with a scene)."""
    feats = model.denormalize(x).cpu()
    joints = model.to_joints(x).cpu()
    if sdf is not None:
        from sceneadapt.scene import to_world

        joints = to_world(joints.double(), torch.tensor([start[0], start[1]], dtype=torch.float64), torch.tensor(start[2], dtype=torch.float64)).float()
    return feats, joints
