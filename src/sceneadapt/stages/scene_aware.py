"""Stage 2: ``SceneAware``, scene-aware inbetweening with SceneCo + a voxel ViT (paper §"Stage 2"),
and text + scene generation with the paper's dual classifier-free guidance.

Training mixes, every step (``SceneAdaptDataModule`` yields ``{"scene": ..., "prior": ...}``):

- a scene–motion inbetweening batch: null text, keyframes every ``s_k`` frames (random phase, first
  and last frames set), the clip's local occupancy grid through the voxel ViT, replaced by the
  learnable null scene for ``scene_drop`` (10%) of the samples;
- a text–motion *prior* batch (prior preservation): the Stage 0 loss with text (dropped for
  ``text_drop`` = 10%), the null scene and no keyframes.

``keyframe_free_prob`` (default 0: the paper) gives that share of the scene samples an all-zero keyframe
mask. Text + scene sampling has no keyframes, a case the paper's Stage 2 never trains; its stride
ablation (sparser keyframes, more scene-awareness) points the same way; the demo recipes use 0.5
(benchmarks/RESULTS.md, "The quick demo's Stage 2: 1,000 steps, half the scene samples keyframe-free").

Frozen: MDM and CaKey. Trained: SceneCo and the voxel ViT. ``adapters=None`` is the paper's
"w/o inbetweening" ablation (SceneCo on the bare Stage 0 model; no keyframes then reach the model,
so its scene batches are plain scene–motion denoising).

The feed-forward baselines of Table 1 trained on text–scene–motion triplets are this stage too:
``adapter="controlnet"`` trains a ControlNet (:mod:`sceneadapt.adapters.controlnet`) in place of SceneCo,
and ``scene_text=True`` keeps the scene batches' captions (``SceneAdaptDataModule(captions="actions")``),
dropped for ``text_drop`` of the samples. Such a model samples with text guidance and the scene in both
terms, ``x̂0 = D(∅,S) + w_t (D(T,S) − D(∅,S))``, its trained condition (OmniControl's sampling of its
ControlNet); ``w_s`` is then unused.

Sampling (§"Text to Scene-aware Motion Generation"): all-zero keyframe mask, and
``x̂0 = D(∅,∅) + w_t (D(T,∅) − D(∅,∅)) + w_s (D(∅,S) − D(∅,∅))`` with the three terms in one batched
backbone call per step. Nothing that depends on neither x_t nor t is recomputed per step: the ViT
runs once per sample, SceneCo's scene keys/values once per sampling run (``handle.static_cache``),
the pad mask is dropped once when nothing is padded, and sparse CaKey, the identity under the
all-zero keyframe mask, is switched off rather than evaluated. A goal pose is one late keyframe.
"""

from __future__ import annotations

import contextlib
import dataclasses
from pathlib import Path
from typing import Any, Literal, Sequence

import torch
from torch import Tensor

from sceneadapt.adapters import ControlNetConfig, SceneCoConfig, inject
from sceneadapt.datamodules.batch import lengths_to_pad_mask, sample_keyframe_mask, sampling_pad_mask
from sceneadapt.diffusion import Guidance, GuidedDenoiser, stack_conditions
from sceneadapt.diffusion.samplers import SamplingOptions
from sceneadapt.errors import InputError
from sceneadapt.scene import LocalGridSpec
from sceneadapt.scene.encoders import DEFAULT_SCENE_ENCODER, SceneEncoder, build_scene_encoder, get_scene_encoder
from sceneadapt.scene.vit import VoxelViTConfig
from sceneadapt.stages.adapted import AdaptedStage
from sceneadapt.stages.common import Conditions, Denoising


class SceneAware(AdaptedStage):
    """Args:
        base_ckpt: Stage 0 checkpoint. adapters: the Stage 1 adapter file (CaKey), or None for the
            single-stage ablation.
        adapter: ``"sceneco"`` (the paper) or ``"controlnet"`` (the Table 1 baseline): which of the two
            configs below is trained.
        sceneco: the SceneCo layers (:class:`~sceneadapt.adapters.SceneCoConfig`: ``scene_tokens``
            ``"patch"`` (paper) or ``"class"`` (Table 5), ``heads``, ``mask_text_token`` (ablation: off));
            ``scene_dim`` and ``num_patches`` left None follow the scene encoder.
        vit: the voxel ViT (:class:`~sceneadapt.scene.VoxelViTConfig`; paper: 512, 4, 4, 6 on a 24³
            grid -> 64 patches).
        grid_extent: the local grid's canonical ``[xlo, xhi, ylo, yhi, zlo, zhi]`` (None: the default,
            :data:`sceneadapt.scene.DEFAULT_EXTENT`); must be the data's (recipes interpolate it), and is
            saved with the encoder (``vit.local_grid``) so that sampling builds the same grid.
        scene_encoder: another registered scene encoder (:mod:`sceneadapt.scene.encoders`) in place of the
            voxel ViT: ``{name, config}`` (``module``: the module that registers it, if sceneadapt does not
            import it); None: the voxel ViT of ``vit``.
        keyframe_stride: ``s_k`` for the scene batches (Table 4 / stride ablation: 20, 40, 60, 80).
        keyframe_free_prob: share of scene samples trained with no keyframes at all (0: the paper).
        endpoint_keys_prob: share of the (keyframed) scene samples keyed at their first and last frames only, so
            the path from start to goal is left to the scene (0: the paper's every-``s_k`` keyframes).
        controlnet: the ControlNet baseline (:class:`~sceneadapt.adapters.ControlNetConfig`); its scene
            width and patch count follow the scene encoder.
        scene_text: train the scene batches with their captions (triplets; module docstring) and sample with
            text guidance over text + scene; False: the paper's null text on scene batches.
        prior_loss: add the text–motion prior loss (ablation: off). prior_weight: its weight.
        text_drop: text dropout on the prior batch. scene_drop: null-scene rate on scene batches.
        optim, losses, sampling: :class:`~sceneadapt.stages.adapted.AdaptedStage`'s; ``sampling.w_t`` and
            ``sampling.w_s`` are the dual guidance's defaults, ``sampling.steps``/``sampler`` ``predict_step``'s.
    """

    scene_kinds = ("sceneco", "controlnet")  # the scene-conditioning adapters this stage trains (``adapter``)

    def __init__(
        self,
        base_ckpt: str,
        adapters: str | None = None,
        sceneco: SceneCoConfig = SceneCoConfig(),
        vit: VoxelViTConfig = VoxelViTConfig(),
        adapter: Literal["sceneco", "controlnet"] = "sceneco",
        controlnet: ControlNetConfig = ControlNetConfig(),
        scene_text: bool = False,
        scene_encoder: dict[str, Any] | None = None,
        grid_extent: list[float] | None = None,
        keyframe_stride: int = 20,
        keyframe_free_prob: float = 0.0,
        endpoint_keys_prob: float = 0.0,
        prior_loss: bool = True,
        prior_weight: float = 1.0,
        text_drop: float = 0.1,
        scene_drop: float = 0.1,
        **kwargs: Any,
    ):
        super().__init__(base_ckpt, **kwargs)
        for name, p in (("text_drop", text_drop), ("scene_drop", scene_drop), ("keyframe_free_prob", keyframe_free_prob),
                        ("endpoint_keys_prob", endpoint_keys_prob)):
            if not 0.0 <= p < 1.0:
                raise InputError(name, f"must be in [0, 1), got {p}")
        self.endpoint_keys_prob = endpoint_keys_prob
        self.keyframe_stride, self.prior_loss, self.prior_weight = keyframe_stride, prior_loss, prior_weight
        self.text_drop, self.scene_drop, self.keyframe_free_prob = text_drop, scene_drop, keyframe_free_prob
        spec = self.backbone.backbone_spec()
        encoder = build_scene_encoder(scene_encoder, vit, grid_extent)
        if adapter not in self.scene_kinds:
            raise InputError("adapter", f"must be 'sceneco' or 'controlnet', got {adapter!r}")
        self.adapter_kind, self.scene_text = adapter, bool(scene_text)
        if adapter == "controlnet":
            layer_config = controlnet_for(ControlNetConfig.coerce(controlnet, "controlnet"), encoder)
        else:
            layer_config = sceneco_for(SceneCoConfig.coerce(sceneco, "sceneco"), encoder)
        if getattr(layer_config, "query_position", "none") == "root" and not self.abs_root:
            raise InputError("sceneco.query_position", "'root' reads each frame's root from global-root features; "
                                                       "the base has abs_root=False")
        self.has_cakey = adapters is not None
        if adapters is not None:
            self.handle = self.load_adapters(adapters)
            if "cakey" not in self.handle.kinds:
                self.handle.remove()
                raise InputError(adapters, f"holds {self.handle.kinds}; Stage 2 builds on a CaKey (Stage 1) adapter file")
            self.handle.freeze()  # CaKey stays as Stage 1 left it
            self.handle.add(adapter, layer_config)
        else:
            self.handle = inject(self.backbone, spec, {adapter: layer_config})
        self.handle.attach_extra("scene_encoder", encoder)

    @property
    def scene_encoder(self) -> SceneEncoder:
        return self.handle.extras["scene_encoder"]

    @property
    def grid_spec(self) -> LocalGridSpec:
        """The local grid the scene encoder takes (extent, occupancy rule): build sampling grids with it."""
        return self.scene_encoder.grid_spec

    def on_fit_start(self) -> None:
        dm = getattr(self.trainer, "datamodule", None)
        theirs = getattr(dm, "grid_spec", None)
        if theirs is not None and theirs != self.grid_spec:
            raise InputError("grid_extent", f"the data's local grid {theirs.to_dict()} is not the model's "
                                            f"{self.grid_spec.to_dict()}: set model.init_args.grid_extent to the data's")

    def encode_scene(self, grid: Tensor) -> tuple[Tensor, Tensor]:
        """``(B, C, G, G, G)`` occupancy -> (patch tokens ``(B, P, d_s)``, class token ``(B, d_s)``)."""
        enc = self.scene_encoder
        want = (enc.in_channels, enc.grid_size, enc.grid_size, enc.grid_size)
        if grid.ndim != 5 or tuple(grid.shape[1:]) != want:
            raise InputError("scene", f"scene grid must be (B, {', '.join(map(str, want))}) for this encoder, got {tuple(grid.shape)}")
        return enc(grid.to(self.device, torch.float32))

    # ------------------------------------------------------------------ training
    def _keyframe_inputs(self, x0: Tensor, lengths: Tensor, generator: torch.Generator | None = None) -> dict[str, Tensor]:
        if not self.has_cakey:
            return {}
        mask = sample_keyframe_mask(lengths.cpu(), x0.shape[1], self.keyframe_stride, generator=generator)
        if self.keyframe_free_prob:  # the sampling condition: text + scene, no keyframes
            mask[torch.rand(mask.shape[0], generator=generator) < self.keyframe_free_prob] = False
        if self.endpoint_keys_prob:  # start and goal only: the path between them is the scene's to find
            ends = (torch.rand(mask.shape[0], generator=generator) < self.endpoint_keys_prob) & mask.any(1)
            last = (lengths.cpu() - 1).clamp_min(0)
            mask[ends] = False
            mask[ends, 0] = True
            mask[ends.nonzero()[:, 0], last[ends]] = True
        return {"keyframes": x0, "key_mask": mask.to(x0.device)}

    def _scene_loss(self, sb: dict, t: Tensor | None = None, x_t: Tensor | None = None, drop: Tensor | None = None,
                    generator: torch.Generator | None = None) -> dict:
        x0, pad = sb["motion"], sb["pad_mask"]
        if x_t is None:
            x_t, t = self.noisy(x0)
        B = x0.shape[0]
        has_scene = sb.get("has_scene", torch.ones(B, dtype=torch.bool, device=x0.device)).clone()
        if drop is None:
            drop = torch.rand(B, device=x0.device) < self.scene_drop
        has_scene &= ~drop
        text_emb, uncond = torch.zeros(B, self.text_dim, device=x0.device), True
        if self.scene_text:  # triplets: the clip's caption, dropped as on the prior batches
            text_emb, uncond = sb["text_emb"], torch.rand(B, device=x0.device) < self.text_drop
        x0_hat = self.adapted_call(x_t, t, text_emb, uncond, pad, scene=self.encode_scene(sb["scene"]),
                                   has_scene=has_scene, **self._keyframe_inputs(x0, sb["lengths"], generator))
        return self.loss(x0, x0_hat, pad)

    def _prior_loss(self, pb: dict, t: Tensor | None = None, x_t: Tensor | None = None, drop: Tensor | None = None) -> dict:
        x0, pad = pb["motion"], pb["pad_mask"]
        if x_t is None:
            x_t, t = self.noisy(x0)
        B = x0.shape[0]
        if drop is None:
            drop = torch.rand(B, device=x0.device) < self.text_drop
        no_keys = {}
        if self.has_cakey:
            no_keys = {"keyframes": torch.zeros_like(x0), "key_mask": torch.zeros_like(pad)}
        x0_hat = self.adapted_call(x_t, t, pb["text_emb"], drop, pad, scene=None,
                                   has_scene=torch.zeros(B, dtype=torch.bool, device=x0.device), **no_keys)
        return self.loss(x0, x0_hat, pad)

    def training_step(self, batch: dict, batch_idx: int) -> Tensor:
        scene = self._scene_loss(batch["scene"])
        self.log_losses("train/scene", scene, batch["scene"]["motion"].shape[0])
        loss = self.frame_weighted(scene["loss"], batch["scene"])
        if self.prior_loss and batch.get("prior") is not None:
            prior = self._prior_loss(batch["prior"])
            self.log_losses("train/prior", prior, batch["prior"]["motion"].shape[0])
            loss = loss + self.prior_weight * self.frame_weighted(prior["loss"], batch["prior"])
        self.log("train/loss", loss, prog_bar=True)
        return loss

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        """Scene-motion loss with the scene, ``scene_gain``: the same loss with the null scene minus it, and
        ``room_gain``: the loss with another clip's grid of the batch (S′, the batch's grids rolled by one)
        minus it (same t, noise and keyframes). A scene gain above zero says the SceneCo layers use the
        scene; a room gain above zero that they use what this clip's room holds, not only what every room's
        grid says (the D(∅,S) vs D(∅,S′) rows of the evaluation, on the val split)."""
        sb = batch["scene"] if "scene" in batch and isinstance(batch["scene"], dict) else batch
        x0 = sb["motion"]
        g = torch.Generator().manual_seed(3000 + batch_idx)
        t = torch.randint(0, self.schedule.num_timesteps, (x0.shape[0],), generator=g).to(x0.device)
        x_t = self.schedule.q_sample(x0, t, torch.randn(x0.shape, generator=g).to(x0))
        state = g.get_state()
        no_drop = torch.zeros(x0.shape[0], dtype=torch.bool, device=x0.device)
        losses = self._scene_loss(sb, t, x_t, drop=no_drop, generator=g)
        null = self._scene_loss(sb, t, x_t, drop=~no_drop, generator=torch.Generator().set_state(state))
        losses["scene_gain"] = null["loss"] - losses["loss"]
        if x0.shape[0] > 1:
            other = self._scene_loss({**sb, "scene": sb["scene"].roll(1, 0)}, t, x_t, drop=no_drop,
                                     generator=torch.Generator().set_state(state))
            losses["room_gain"] = other["loss"] - losses["loss"]
        self.log_losses(self.eval_prefix, losses, x0.shape[0])

    # ------------------------------------------------------------------ sampling
    def denoiser(self, conditions: Conditions, lengths: Tensor | Sequence[int], sampling: SamplingOptions) -> Denoising:
        """Text + scene generation with dual CFG at ``sampling.w_t`` / ``w_s`` (None: the module's): the terms
        ``(∅,∅) (T,∅) (∅,S)`` in one batched call. ``conditions.scene`` ``(B, 1, 24, 24, 24)`` (grids of
        :meth:`local_scene` / :attr:`grid_spec`; None: the null scene in every term) is encoded once per
        sample; keyframes (a goal pose: one late keyframe) reach the model through CaKey, an all-zero
        keyframe mask when none are given (sparse CaKey, then the identity, is switched off for the run)."""
        text_emb, lengths = self.conditions_batch(conditions, lengths)
        scene, keyframes, key_mask = conditions.scene, conditions.keyframes, conditions.key_mask
        B = text_emb.shape[0]
        T = int(lengths.max()) if key_mask is None else key_mask.shape[1]
        pad = lengths_to_pad_mask(lengths, T)
        w_t = self.guidance if sampling.w_t is None else sampling.w_t
        w_s = self.scene_guidance if sampling.w_s is None else sampling.w_s
        guidance = Guidance.dual(w_t, w_s)  # validates both weights (finite, >= 0)
        if scene is None:  # every term then uses the null scene
            tokens: tuple = (None, None)
            has = torch.zeros(B, dtype=torch.bool, device=self.device)
        else:
            with torch.inference_mode():
                tokens = self.encode_scene(scene)  # once per sample, reused at every step
            has = torch.ones(B, dtype=torch.bool, device=self.device)
        keys, skip_cakey = {}, False
        if self.has_cakey:
            if key_mask is None:  # m^{1:N} = 0
                # sparse CaKey is then exactly the identity: skipped outright; the dense ablation is not
                skip_cakey = bool(self.handle.configs["cakey"].sparse)
                key_mask = torch.zeros(B, T, dtype=torch.bool, device=self.device)
                keyframes = torch.zeros(B, T, 263, device=self.device)
            elif keyframes is None or keyframes.shape != (B, T, 263) or key_mask.dtype != torch.bool:
                raise InputError("keyframes", f"need keyframes ({B}, {T}, 263) and a bool key_mask ({B}, {T})")
            if not skip_cakey:
                keys = {"keyframes": keyframes.to(self.device), "key_mask": key_mask.to(self.device)}
        elif key_mask is not None:
            raise InputError("keyframes", "this model was trained without Stage 1 (no CaKey): it cannot take keyframes")
        yes = torch.ones(B, dtype=torch.bool, device=self.device)
        no = ~yes
        mp = sampling_pad_mask(pad)
        per_term = []
        terms = ((yes, no), (text_emb.abs().sum(-1) == 0, no), (yes, has))  # (∅,∅) (T,∅) (∅,S)
        if self.scene_text:  # trained on triplets: (∅,S) (T,S), text guidance (module docstring)
            guidance, terms = Guidance.text(w_t), ((yes, has), (text_emb.abs().sum(-1) == 0, has))
        for text_null, scene_on in terms:
            per_term.append({"text_emb": text_emb, "uncond": text_null, "pad_mask": mp, "patch": tokens[0],
                             "cls": tokens[1], "has_scene": scene_on, **keys})

        def model_fn(x, t, c):
            extra = {k: c[k] for k in ("keyframes", "key_mask") if k in c}
            scene_in = None if c["patch"] is None else (c["patch"], c["cls"])
            return self.adapted_call(x, t, c["text_emb"], c["uncond"], c["pad_mask"], scene=scene_in,
                                     has_scene=c["has_scene"], **extra)

        warp_keys = (keys["keyframes"], keys["key_mask"]) if keys else None  # what keyframe_warp warps x̂0 through
        skip = self.handle.disabled("cakey") if skip_cakey else contextlib.nullcontext()
        return Denoising(GuidedDenoiser(model_fn, guidance), stack_conditions(per_term), pad, keys=warp_keys, context=skip)

    def local_scene(self, sdf: Any, start: Sequence[float]) -> Tensor:
        """``(1, 1, G, G, G)``: the grid this model's scene encoder was trained on (its extent and occupancy
        rule, :attr:`grid_spec`) of the scene ``sdf`` around ``start`` = (x, z, heading)."""
        return self.grid_spec.grid(sdf, torch.tensor([start[0], start[1]]), torch.tensor(start[2]))[None, None]

    @classmethod
    def from_adapter_file(cls, base_ckpt: str | Path, adapters: str | Path) -> "SceneAware":
        """Rebuild from the portable pair (Stage 0 checkpoint, Stage 2 adapter file): the file's configs are
        the stage's (``SceneCoConfig.from_dict(saved)``, the scene encoder's registered config, the sampling
        defaults: guidance weights and interval)."""
        from sceneadapt.adapters import read_adapter_config

        config = read_adapter_config(adapters)
        kind = next((k for k in cls.scene_kinds if k in config["kinds"]), None)
        if kind is None:
            raise InputError(adapters, f"holds only {config['kinds']}: Stage 2 generation needs SceneCo or ControlNet")
        enc = (config.get("extra_modules") or {}).get("scene_encoder") or {}
        if enc.get("config") is None:
            raise InputError(adapters, "holds no scene encoder config (extra_modules.scene_encoder)")
        entry = get_scene_encoder(str(enc.get("class", DEFAULT_SCENE_ENCODER)), str(adapters), enc.get("module"))
        try:
            saved = entry.saved_config(enc["config"])
        except (TypeError, ValueError) as e:
            raise InputError(adapters, f"bad scene encoder config ({e})") from None
        encoder = {"vit": saved} if entry.name == DEFAULT_SCENE_ENCODER else \
            {"scene_encoder": {"name": entry.name, "config": saved.to_dict(), "module": entry.module}}
        try:
            layers = (SceneCoConfig if kind == "sceneco" else ControlNetConfig).from_dict(config["configs"][kind])
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(adapters, f"bad {kind!r} config ({e})") from None
        scene_text = bool((config.get("training") or {}).get("scene_text", False))
        module = cls(str(base_ckpt), adapters=None, adapter=kind, **{kind: layers}, **encoder, scene_text=scene_text,
                     sampling=cls.saved_sampling(adapters, config))
        module.handle.remove()
        module.handle = module.load_adapters(adapters)
        module.has_cakey = "cakey" in module.handle.kinds
        return module.eval()

    def predict_step(self, batch: dict, batch_idx: int) -> dict[str, Any]:
        x = self.sample(Conditions(text_emb=batch["text_emb"], scene=batch.get("scene")), batch["lengths"],
                        self.default_sampling(progress=False))
        return {"motion": x, "joints": self.to_joints(x), "lengths": batch["lengths"]}


def controlnet_for(controlnet: ControlNetConfig, encoder: SceneEncoder) -> ControlNetConfig:
    """``controlnet`` with ``scene_dim``/``num_patches`` taken from the scene encoder (set ones must agree)."""
    for name, value in (("scene_dim", encoder.width), ("num_patches", encoder.num_patches)):
        given = getattr(controlnet, name)
        if given is not None and given != value:
            raise InputError(f"controlnet.{name}", f"is {given}, but the scene encoder gives {value} (leave it unset)")
    return dataclasses.replace(controlnet, scene_dim=encoder.width, num_patches=encoder.num_patches)


def sceneco_for(sceneco: SceneCoConfig, encoder: SceneEncoder) -> SceneCoConfig:
    """``sceneco`` with ``scene_dim``/``num_patches`` (and, for ``query_position="root"``, ``patch_layout``)
    taken from the scene encoder (set ones must agree)."""
    want: dict[str, Any] = {"scene_dim": encoder.width, "num_patches": encoder.num_patches}
    if sceneco.query_position == "root":
        layout = getattr(encoder, "patch_layout", None)
        if layout is None:
            raise InputError("sceneco.query_position", f"'root' needs the tokens' places; {type(encoder).__name__} "
                                                       "has no patch_layout")
        want["patch_layout"] = layout
    for name, value in want.items():
        given = getattr(sceneco, name)
        if given is not None and given != value:
            raise InputError(f"sceneco.{name}", f"is {given}, but the scene encoder gives {value} (leave it unset)")
    return dataclasses.replace(sceneco, **want)
