"""Evaluation recipes: one YAML file (read with omegaconf, ``${...}`` interpolation allowed) names
everything an evaluation run needs. It is parsed into :class:`EvalRecipe`, typed dataclasses one per
section, by jsonargparse, the machinery that parses the training recipes: an unknown key, a value of
the wrong type or out of range is one line naming the file and the key. Paths are relative to the
working directory, as in the training recipes. See ``recipes/eval/demo.yaml`` for a commented
example; the sections::

    data:      {humanml3d: DIR, trumans: DIR}            # the two release layouts (or world: DIR)
    evalset:   {path: FILE, num: N, seed: S, split: test}  # built with the Scenes builder if missing
    evaluator: CKPT | {kind: contrastive, path: CKPT} | {kind: t2m, path: DIR}
    stage0:    CKPT                                      # MDM baseline, base of every adapter file
    sampling:  {sampler: ddim, steps: 50, spacing: uniform, keyframe_warp: none, w_t: 2.5, batch_size: 64, precision: auto}   # old bf16: true|false still read
               # (sampler, steps, spacing unset: the sampler quality table's choice, diffusion/sampler_quality.py)
    w_s:       [0, 0.3, 0.5, 1, 2]                       # SceneAdapt's sweep (Table 1)
    protocol:  {replications: 20, num_samples: 1000, seed: 0, diversity_pairs: 300, max_frames: null}
    scene:     {sceneadapt: FILE, extra: [{name, adapters, w_s: [..], optional, role}], scene_term: true}
    inbetween: {keyframe_stride: 20, imputation: true, lora: FILE, cakey: FILE, extra: [...],
                condmdi: CKPT | {path: CKPT, optional: true}}   # CondMDI: a stage checkpoint (stages/condmdi.py)
    scene_inbetween: {keyframe_stride: 40, split: test, clip_stride: null, w_s: 1.0, enabled: true}   # Table 4
    probes:    {enabled: false, num: 32, w_s: 1.0, caption: ..., box_distance: 1.5, ...}   # eval/probes.py
    dno:       {enabled: false, num_samples: 32, iterations: 500, lr: 0.05, ddim_steps: 10, margin: 0.0, ...}   # eval/dno.py
    real_motion: true                                    # the real-motion rows (no model needed)
    out:       DIR
    save_joints: false                                   # also keep world joints per sample

A method file may be ``null`` (the row is left out); an ``extra`` row with ``optional: true`` whose
file is absent is reported as "not evaluated" instead of failing the run. An extra scene row's ``role``
(e.g. ``triplet_controlnet``) says what it is; left out, the adapter file's records tell (a file trained on
triplets: ``triplet_controlnet`` / ``triplet_sceneco``; no CaKey: ``single_stage``; ...).

A recipe with no ``stage0`` and no ``evaluator`` is a **world check**: only the real-motion rows, with
their scene metrics and grid coverage, in a minute (``protocol.max_frames``, default 196, caps the clips
then; with a Stage 0 model its window does). Without an evaluator the text metrics (R-precision, FID)
are left out. ``scene_inbetween`` (the paper's Table 4: scene-aware inbetweening on the scene clips of
a TRUMANS split, Stage 1 CaKey against Stage 2 at Stage 2's keyframe stride, no text) runs when the
recipe has both ``inbetween.cakey`` and ``scene.sceneadapt``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Optional, Union

from sceneadapt.config import at_least
from sceneadapt.diffusion.guidance import check_interval
from sceneadapt.diffusion.sampler_quality import default_sampling
from sceneadapt.diffusion.samplers import SAMPLERS
from sceneadapt.diffusion.schedule import SPACINGS
from sceneadapt.errors import InputError
from sceneadapt.eval.dno import DNOSpec
from sceneadapt.eval.probes import ProbeConfig
from sceneadapt.eval.rows import MethodRow, Role
from sceneadapt.motion.warp import KEYFRAME_WARPS
from sceneadapt.precision import PRECISIONS

DEFAULT_W_S = (0.0, 0.3, 0.5, 1.0, 2.0)
DEFAULT_MAX_FRAMES = 196  # clip cap of a world check (no Stage 0 window): the paper's window
Split = Literal["train", "val", "test"]


def _weights(key: str, values: tuple[float, ...]) -> None:
    if not values:
        raise ValueError(f"{key} must be a non-empty list of numbers")
    for i, w in enumerate(values):
        at_least(f"{key}[{i}]", w, 0.0)


@dataclass(frozen=True)
class DataPaths:
    """The HumanML3D and TRUMANS layouts, or a ``world`` folder holding both (``sceneadapt synth``)."""

    humanml3d: Optional[str] = None
    trumans: Optional[str] = None
    world: Optional[str] = None

    def __post_init__(self) -> None:
        if self.world:
            object.__setattr__(self, "humanml3d", self.humanml3d or f"{self.world}/humanml3d")
            object.__setattr__(self, "trumans", self.trumans or f"{self.world}/trumans")


@dataclass(frozen=True)
class EvalSetSpec:
    path: str  # built there (sceneadapt evalset) when missing
    num: Optional[int] = None
    seed: int = 0
    split: Split = "test"

    def __post_init__(self) -> None:
        at_least("evalset.num", self.num, 1)


@dataclass(frozen=True)
class EvaluatorSpec:
    path: str
    kind: Literal["contrastive", "t2m"] = "contrastive"


@dataclass(frozen=True)
class SamplingSpec:
    """``precision``: auto | fp32 | bf16 (None: ``auto``, or what the old ``bf16: true|false`` says:
    ``bf16`` / ``fp32``); :attr:`mode` is the one that applies."""

    # unset: the sampler quality table's choice, the fewest steps matching the paper's DDIM 50 (docs/sampling.md,
    # "Defaults, and why"); the paper's protocol is sampler: ddim, steps: 50, spacing: uniform
    sampler: str = field(default_factory=lambda: default_sampling().sampler)
    steps: int = field(default_factory=lambda: default_sampling().steps)
    spacing: str = field(default_factory=lambda: default_sampling().spacing)  # uniform (MDM's) | quadratic | logsnr | karras
    guidance_interval: Optional[tuple[float, float]] = None  # [σ_lo, σ_hi]: guide only there (None: every step)
    keyframe_warp: str = "none"  # none (the paper's) | root | all: x̂0 warped through the keyframes of every row with keyframes
    anchor_start: bool = True  # every generated row's first frame at its entry's start pose (docs/sampling.md)
    w_t: float = 2.5
    batch_size: int = 64
    precision: Optional[str] = None
    bf16: Optional[bool] = None

    def __post_init__(self) -> None:
        if self.sampler not in SAMPLERS:
            raise ValueError(f"sampling.sampler must be one of {' | '.join(SAMPLERS)}, got {self.sampler!r}")
        if self.spacing not in SPACINGS:
            raise ValueError(f"sampling.spacing must be one of {' | '.join(SPACINGS)}, got {self.spacing!r}")
        if self.keyframe_warp not in KEYFRAME_WARPS:
            raise ValueError(f"sampling.keyframe_warp must be one of {' | '.join(KEYFRAME_WARPS)}, got {self.keyframe_warp!r}")
        object.__setattr__(self, "guidance_interval", check_interval(self.guidance_interval, "sampling.guidance_interval"))
        if self.bf16 is not None and self.precision is not None:
            raise ValueError("give sampling.precision or the old sampling.bf16, not both")
        if self.mode not in PRECISIONS:
            raise ValueError(f"sampling.precision must be one of {' | '.join(PRECISIONS)}, got {self.mode!r}")
        at_least("sampling.steps", self.steps, 1)
        at_least("sampling.w_t", self.w_t, 0.0)
        at_least("sampling.batch_size", self.batch_size, 1)

    @property
    def mode(self) -> str:
        return self.precision or ("auto" if self.bf16 is None else "bf16" if self.bf16 else "fp32")


@dataclass(frozen=True)
class ProtocolSpec:
    replications: int = 20
    num_samples: int = 1000
    seed: int = 0
    diversity_pairs: int = 300
    max_frames: Optional[int] = None

    def __post_init__(self) -> None:
        for key, low in (("replications", 1), ("num_samples", 32), ("diversity_pairs", 1), ("max_frames", 2)):
            at_least(f"protocol.{key}", getattr(self, key), low)


@dataclass(frozen=True)
class ExtraRow:
    """An additional method row: an adapter file, its display name, optional w_s values (scene rows) and
    role (a :class:`~sceneadapt.eval.rows.Role` value; None: read from the adapter file)."""

    name: str
    adapters: str
    w_s: Optional[tuple[float, ...]] = None
    optional: bool = False
    role: Optional[str] = None

    def __post_init__(self) -> None:
        if not self.name or not self.adapters:
            raise ValueError("an extra row needs a name and an adapters file")
        if self.role is not None and self.role not in Role.__members__.values():
            raise ValueError(f"extra row {self.name!r}: unknown role {self.role!r} (roles: {', '.join(Role)})")
        if self.w_s is not None:
            _weights(f"extra row {self.name!r} w_s", self.w_s)


@dataclass(frozen=True)
class SceneRows:
    """``scene_term``: also run SceneAdapt with no text (w_t = 0) at w_s = 0 and 1, i.e. ``D(∅,∅)`` and
    ``D(∅,S)``: the scene term of dual CFG is their difference, so unless ``D(∅,S)`` collides less than
    ``D(∅,∅)`` no w_s can lower CFR; and ``D(∅,S′)``, the second given another room's grid, the control that
    says how much of that is this room's geometry (three rows, no paper claim; docs/sampling.md, "The scene
    term alone")."""

    sceneadapt: Optional[str] = None
    extra: list[ExtraRow] = field(default_factory=list)
    scene_term: bool = True


@dataclass(frozen=True)
class StageCheckpoint:
    """A method row read from a stage checkpoint (CondMDI's: the whole network), and whether an absent file
    only leaves it out (``optional``)."""

    path: str
    optional: bool = False


@dataclass(frozen=True)
class InbetweenRows:
    keyframe_stride: int = 20
    imputation: bool = True
    lora: Optional[str] = None
    cakey: Optional[str] = None
    extra: list[ExtraRow] = field(default_factory=list)
    condmdi: Union[str, StageCheckpoint, None] = None

    def __post_init__(self) -> None:
        at_least("inbetween.keyframe_stride", self.keyframe_stride, 1)
        if isinstance(self.condmdi, str):
            object.__setattr__(self, "condmdi", StageCheckpoint(self.condmdi))


@dataclass(frozen=True)
class SceneInbetweenSpec:
    enabled: bool = True
    keyframe_stride: int = 40
    split: Split = "test"
    clip_stride: Optional[int] = None
    w_s: float = 1.0

    def __post_init__(self) -> None:
        at_least("scene_inbetween.keyframe_stride", self.keyframe_stride, 1)
        at_least("scene_inbetween.clip_stride", self.clip_stride, 1)
        at_least("scene_inbetween.w_s", self.w_s, 0.0)


@dataclass(frozen=True)
class EvalRecipe:
    """A whole evaluation recipe (sections as in the module docstring); checked across sections here."""

    out: str
    evalset: EvalSetSpec
    data: DataPaths = field(default_factory=DataPaths)
    evaluator: Union[str, EvaluatorSpec, None] = None
    stage0: Optional[str] = None
    sampling: SamplingSpec = field(default_factory=SamplingSpec)
    w_s: tuple[float, ...] = DEFAULT_W_S
    protocol: ProtocolSpec = field(default_factory=ProtocolSpec)
    scene: SceneRows = field(default_factory=SceneRows)
    inbetween: InbetweenRows = field(default_factory=InbetweenRows)
    scene_inbetween: SceneInbetweenSpec = field(default_factory=SceneInbetweenSpec)
    probes: ProbeConfig = field(default_factory=ProbeConfig)
    dno: DNOSpec = field(default_factory=DNOSpec)  # Table 1's noise-optimisation row on Stage 0 (eval/dno.py)
    real_motion: bool = True
    save_joints: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.evaluator, str):
            object.__setattr__(self, "evaluator", EvaluatorSpec(self.evaluator))
        _weights("w_s", self.w_s)
        models = [k for k, v in (("scene.sceneadapt", self.scene.sceneadapt), ("inbetween.lora", self.inbetween.lora),
                                 ("inbetween.cakey", self.inbetween.cakey), ("inbetween.condmdi", self.inbetween.condmdi)) if v]
        models += [f"{k}.extra" for k, d in (("scene", self.scene), ("inbetween", self.inbetween)) if d.extra]
        if models and not self.stage0:
            raise ValueError(f"names {', '.join(models)} but no stage0 (every adapter row is built on it)")
        if self.dno.enabled and not self.stage0:
            raise ValueError("dno.enabled needs a stage0 (DNO optimises Stage 0's sampling)")
        if not self.stage0 and not self.real_motion:
            raise ValueError("has no rows at all: no stage0 (so no model rows) and real_motion: false")
        if not self.data.humanml3d or not self.data.trumans:
            raise ValueError("data needs humanml3d and trumans folders (or a world folder holding both)")
        if self.stage0 and self.evaluator is None:
            raise ValueError("names a stage0 but no evaluator: model rows need one for R-precision and FID")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def with_out(self, out: str) -> "EvalRecipe":
        return dataclasses.replace(self, out=str(out))

    def required_files(self) -> list[tuple[str, str]]:
        """``(recipe key, path)`` of every file the run cannot do without (checked before any work)."""
        ev = self.evaluator.path if self.evaluator is not None else None
        files = [(k, v) for k, v in (("stage0", self.stage0), ("evaluator", ev), ("scene.sceneadapt", self.scene.sceneadapt),
                                     ("inbetween.lora", self.inbetween.lora), ("inbetween.cakey", self.inbetween.cakey)) if v]
        files += [(f"extra row {r.name!r}", r.adapters) for r in self.scene.extra + self.inbetween.extra if not r.optional]
        cm = self.inbetween.condmdi
        files += [("inbetween.condmdi", cm.path)] if cm is not None and not cm.optional else []
        return files

    def scene_methods(self) -> list[MethodRow]:
        """Table 1's adapter rows: SceneAdapt over the ``w_s`` sweep, then the extra rows (at 0.5 unless given)."""
        rows = [MethodRow("SceneAdapt", Role.SCENEADAPT, self.scene.sceneadapt, self.w_s)] if self.scene.sceneadapt else []
        return rows + [MethodRow(x.name, Role(x.role or Role.SCENE_EXTRA), x.adapters, x.w_s or (0.5,), x.optional)
                       for x in self.scene.extra]

    def inbetween_methods(self) -> list[MethodRow]:
        """Table 3's trained rows: MDM + LoRA, CondMDI (a stage checkpoint), CaKey, then the extra rows (ablation
        files of either adapter kind)."""
        ib = self.inbetween
        rows = [MethodRow(name, role, path, kinds=(role,)) for name, role, path in
                (("MDM + LoRA", Role.LORA, ib.lora), ("CaKey (ours)", Role.CAKEY, ib.cakey)) if path]
        if ib.condmdi is not None:
            rows.insert(len(rows) - bool(ib.cakey), MethodRow("CondMDI", Role.CONDMDI, ib.condmdi.path,
                                                              optional=ib.condmdi.optional))
        return rows + [MethodRow(x.name, Role.INBETWEEN_EXTRA, x.adapters, optional=x.optional) for x in ib.extra]


def _parser():
    from jsonargparse import ArgumentParser

    parser = ArgumentParser(exit_on_error=False)
    parser.add_class_arguments(EvalRecipe, "recipe")
    return parser


def _one_line(e: Exception) -> str:
    msg = " ".join(str(e).split()).replace('Parser key "recipe.', 'key "').replace("Group 'recipe' does not accept", "unknown key:")
    msg = msg.replace("recipe.", "")
    return msg.split(" - Expected a <class 'NoneType'>")[0][:300]


def load_recipe(path: str | Path, overrides: dict[str, Any] | None = None) -> EvalRecipe:
    """Read and validate an evaluation recipe; ``overrides`` (e.g. from the CLI) use dotted keys
    such as ``"protocol.replications"``. Every fault raises :class:`InputError` naming the file."""
    import yaml
    from jsonargparse import ArgumentError
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "evaluation recipe not found")
    try:
        conf = OmegaConf.load(path)
        for key, value in (overrides or {}).items():
            OmegaConf.update(conf, key, value, force_add=True)
        raw = OmegaConf.to_container(conf, resolve=True)
    except (OmegaConfBaseException, ValueError, yaml.YAMLError) as e:  # YAML syntax or a bad interpolation
        raise InputError(path, f"not a readable recipe ({' '.join(str(e).split())[:200]})") from None
    if not isinstance(raw, dict):
        raise InputError(path, "a recipe must be a mapping of keys")
    parser = _parser()
    try:
        return parser.instantiate(parser.parse_object({"recipe": raw})).recipe
    except (ArgumentError, ValueError, TypeError) as e:
        raise InputError(path, _one_line(e)) from None


def check_files(recipe: EvalRecipe, recipe_path: str | Path) -> None:
    """Every required file must exist before any model is loaded (one line naming the first missing)."""
    for key, f in recipe.required_files():
        if not Path(f).exists():
            raise InputError(f, f"not found (recipe {recipe_path}, {key})")
    for key, d in (("data.humanml3d", recipe.data.humanml3d), ("data.trumans", recipe.data.trumans)):
        if not Path(d).is_dir():
            raise InputError(d, f"folder not found (recipe {recipe_path}, {key})")
    if not (Path(recipe.data.trumans) / "Scene").is_dir():
        raise InputError(Path(recipe.data.trumans) / "Scene",
                         f"folder not found: the world has no scenes (recipe {recipe_path}, data.trumans)")
