"""Evaluation recipes: one YAML file (read with omegaconf, ``${...}`` interpolation allowed) names
everything an evaluation run needs. Paths are relative to the working directory, as in the
training recipes. See ``recipes/eval/demo.yaml`` for a commented example; the keys::

    data:      {humanml3d: DIR, trumans: DIR}            # the two release layouts (or world: DIR)
    evalset:   {path: FILE, num: N, seed: S, split: test}  # built with the Scenes builder if missing
    evaluator: CKPT | {kind: contrastive, path: CKPT} | {kind: t2m, path: DIR}
    stage0:    CKPT                                      # MDM baseline, base of every adapter file
    sampling:  {sampler: ddim, steps: 50, w_t: 2.5, batch_size: 64, precision: auto}   # old bf16: true|false still read
    w_s:       [0, 0.3, 0.5, 1, 2]                       # SceneAdapt's sweep (Table 1)
    protocol:  {replications: 20, num_samples: 1000, seed: 0, diversity_pairs: 300, max_frames: null}
    scene:     {sceneadapt: FILE, extra: [{name, adapters, w_s: [..], optional}]}
    inbetween: {keyframe_stride: 20, imputation: true, lora: FILE, cakey: FILE, extra: [...]}
    scene_inbetween: {keyframe_stride: 40, split: test, clip_stride: null, w_s: 1.0}   # Table 4
    real_motion: true                                    # the real-motion rows (no model needed)
    out:       DIR
    save_joints: false                                   # also keep world joints per sample

A method file may be ``null`` (the row is left out); an ``extra`` row with ``optional: true`` whose
file is absent is reported as "not evaluated" instead of failing the run.

A recipe with no ``stage0`` and no ``evaluator`` is a **world check**: only the real-motion rows, with
their scene metrics and grid coverage, in a minute (``protocol.max_frames``, default 196, caps the clips
then; with a Stage 0 model its window does). Without an evaluator the text metrics (R-precision, FID)
are left out. ``scene_inbetween`` (the paper's Table 4: scene-aware inbetweening on the scene clips of
a TRUMANS split, Stage 1 CaKey against Stage 2 at Stage 2's keyframe stride, no text) runs when the
recipe has both ``inbetween.cakey`` and ``scene.sceneadapt``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from sceneadapt.diffusion.samplers import SAMPLERS
from sceneadapt.errors import InputError
from sceneadapt.eval.rows import MethodRow, Role
from sceneadapt.precision import PRECISIONS

DEFAULT_W_S = (0.0, 0.3, 0.5, 1.0, 2.0)
KNOWN_KEYS = {"data", "evalset", "evaluator", "stage0", "sampling", "w_s", "protocol", "scene", "inbetween", "out",
              "save_joints", "scene_inbetween", "real_motion"}
DEFAULT_MAX_FRAMES = 196  # clip cap of a world check (no Stage 0 window): the paper's window


@dataclass(frozen=True)
class ExtraRow:
    """An additional method row: an adapter file, its display name, optional w_s values (scene rows)."""

    name: str
    adapters: str
    w_s: tuple[float, ...] | None = None
    optional: bool = False


@dataclass
class EvalRecipe:
    humanml3d: str
    trumans: str
    evalset: str
    evaluator_kind: str  # "contrastive" | "t2m"
    evaluator: str | None
    stage0: str | None
    out: str
    max_frames: int | None = None
    evalset_num: int | None = None
    evalset_seed: int = 0
    evalset_split: str = "test"
    sampler: str = "ddim"  # the paper's protocol; dpm++2m reaches it in fewer steps (benchmarks/bench_sampler_quality.py)
    steps: int = 50
    w_t: float = 2.5
    batch_size: int = 64
    precision: str = "auto"
    w_s: tuple[float, ...] = DEFAULT_W_S
    replications: int = 20
    num_samples: int = 1000
    seed: int = 0
    diversity_pairs: int = 300
    sceneadapt: str | None = None
    scene_extra: list[ExtraRow] = field(default_factory=list)
    keyframe_stride: int = 20
    imputation: bool = True
    lora: str | None = None
    cakey: str | None = None
    inbetween_extra: list[ExtraRow] = field(default_factory=list)
    scene_inbetween: bool = True
    scene_keyframe_stride: int = 40
    scene_split: str = "test"
    scene_clip_stride: int | None = None
    scene_w_s: float = 1.0
    real_motion: bool = True
    save_joints: bool = False

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def scene_methods(self) -> list[MethodRow]:
        """Table 1's adapter rows: SceneAdapt over the ``w_s`` sweep, then the extra rows (at 0.5 unless given)."""
        rows = [MethodRow("SceneAdapt", Role.SCENEADAPT, self.sceneadapt, self.w_s)] if self.sceneadapt else []
        return rows + [MethodRow(x.name, Role.SCENE_EXTRA, x.adapters, x.w_s or (0.5,), x.optional) for x in self.scene_extra]

    def inbetween_methods(self) -> list[MethodRow]:
        """Table 3's adapter rows: MDM + LoRA, CaKey, then the extra rows (ablation files of either kind)."""
        rows = [MethodRow(name, role, path, kinds=(role,)) for name, role, path in
                (("MDM + LoRA", Role.LORA, self.lora), ("CaKey (ours)", Role.CAKEY, self.cakey)) if path]
        return rows + [MethodRow(x.name, Role.INBETWEEN_EXTRA, x.adapters, optional=x.optional) for x in self.inbetween_extra]

    def required_files(self) -> list[tuple[str, str]]:
        """``(recipe key, path)`` of every file the run cannot do without (checked before any work)."""
        files = [(k, v) for k, v in (("stage0", self.stage0), ("evaluator", self.evaluator)) if v]
        files += [(k, v) for k, v in (("scene.sceneadapt", self.sceneadapt), ("inbetween.lora", self.lora),
                                      ("inbetween.cakey", self.cakey)) if v]
        files += [(f"extra row {r.name!r}", r.adapters) for r in self.scene_extra + self.inbetween_extra if not r.optional]
        return files


def _number(path: str, key: str, v: Any, *, integer: bool = False, low: float | None = None) -> Any:
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))
    if integer:
        ok = ok and float(v) == int(v)
    if not ok or (low is not None and v < low):
        kind = "an integer" if integer else "a finite number"
        raise InputError(path, f"{key} must be {kind}{f' >= {low:g}' if low is not None else ''}, got {v!r}")
    return int(v) if integer else float(v)


def _choice(path: str, key: str, v: Any, allowed: tuple[str, ...]) -> str:
    if v not in allowed:
        raise InputError(path, f"{key} must be one of {' | '.join(allowed)}, got {v!r}")
    return str(v)


def _precision(path: str, sampling: dict) -> str:
    """``sampling.precision``; the old ``sampling.bf16: true|false`` means ``bf16`` / ``fp32``."""
    if "bf16" in sampling:
        if "precision" in sampling:
            raise InputError(path, "give sampling.precision or the old sampling.bf16, not both")
        if not isinstance(sampling["bf16"], bool):
            raise InputError(path, f"sampling.bf16 must be true or false, got {sampling['bf16']!r}")
        return "bf16" if sampling["bf16"] else "fp32"
    return _choice(path, "sampling.precision", sampling.get("precision", "auto"), PRECISIONS)


def _weights(path: str, key: str, v: Any) -> tuple[float, ...]:
    if not isinstance(v, (list, tuple)) or not v:
        raise InputError(path, f"{key} must be a non-empty list of numbers, got {v!r}")
    return tuple(_number(path, f"{key}[{i}]", w, low=0.0) for i, w in enumerate(v))


def _extra_rows(path: str, key: str, rows: Any) -> list[ExtraRow]:
    if rows is None:
        return []
    if not isinstance(rows, list):
        raise InputError(path, f"{key} must be a list of {{name, adapters}} entries")
    out = []
    for i, r in enumerate(rows):
        if not isinstance(r, dict) or not r.get("name") or not r.get("adapters"):
            raise InputError(path, f"{key}[{i}] needs a name and an adapters file")
        unknown = set(r) - {"name", "adapters", "w_s", "optional"}
        if unknown:
            raise InputError(path, f"{key}[{i}] has unknown keys {sorted(unknown)}")
        ws = _weights(path, f"{key}[{i}].w_s", r["w_s"]) if r.get("w_s") is not None else None
        out.append(ExtraRow(str(r["name"]), str(r["adapters"]), ws, bool(r.get("optional", False))))
    return out


def load_recipe(path: str | Path, overrides: dict[str, Any] | None = None) -> EvalRecipe:
    """Read and validate an evaluation recipe; ``overrides`` (e.g. from the CLI) use dotted keys
    such as ``"protocol.replications"``. Every fault raises :class:`InputError` naming the file."""
    import yaml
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
    p = str(path)
    unknown = set(raw) - KNOWN_KEYS
    if unknown:
        raise InputError(p, f"unknown keys {sorted(unknown)} (known: {sorted(KNOWN_KEYS)})")
    if not raw.get("out"):
        raise InputError(p, "the recipe must name 'out'")
    sc, ib, sib = raw.get("scene") or {}, raw.get("inbetween") or {}, raw.get("scene_inbetween") or {}
    models = [k for k, v in (("scene.sceneadapt", sc.get("sceneadapt")), ("inbetween.lora", ib.get("lora")),
                             ("inbetween.cakey", ib.get("cakey"))) if v] + [f"{k}.extra" for k, d in (("scene", sc), ("inbetween", ib)) if d.get("extra")]
    if models and not raw.get("stage0"):
        raise InputError(p, f"names {', '.join(models)} but no stage0 (every adapter row is built on it)")
    real_motion = raw.get("real_motion", True)
    if not isinstance(real_motion, bool):
        raise InputError(p, f"real_motion must be true or false, got {real_motion!r}")
    if not raw.get("stage0") and not real_motion:
        raise InputError(p, "has no rows at all: no stage0 (so no model rows) and real_motion: false")
    data = raw.get("data") or {}
    world = data.get("world")
    hml = data.get("humanml3d") or (f"{world}/humanml3d" if world else None)
    tru = data.get("trumans") or (f"{world}/trumans" if world else None)
    if not hml or not tru:
        raise InputError(p, "data needs humanml3d and trumans folders (or a world folder holding both)")
    ev = raw.get("evaluator")
    if isinstance(ev, str):
        ev = {"kind": "contrastive", "path": ev}
    if ev is None:
        if raw.get("stage0"):
            raise InputError(p, "names a stage0 but no evaluator: model rows need one for R-precision and FID")
        ev = {"kind": "contrastive", "path": None}
    elif not isinstance(ev, dict) or ev.get("kind", "contrastive") not in ("contrastive", "t2m") or not ev.get("path"):
        raise InputError(p, "evaluator must be a checkpoint path or {kind: contrastive|t2m, path: ...}")
    es = raw.get("evalset") or {}
    if not es.get("path"):
        raise InputError(p, "evalset.path is required (the file is built there when missing)")
    sm, pr = raw.get("sampling") or {}, raw.get("protocol") or {}
    unknown = set(sib) - {"keyframe_stride", "split", "clip_stride", "w_s", "enabled"}
    if unknown:
        raise InputError(p, f"scene_inbetween has unknown keys {sorted(unknown)}")
    if str(sib.get("split", "test")) not in ("train", "val", "test"):
        raise InputError(p, f"scene_inbetween.split must be train, val or test, got {sib.get('split')!r}")
    recipe = EvalRecipe(
        humanml3d=str(hml), trumans=str(tru), evalset=str(es["path"]), evaluator_kind=ev.get("kind", "contrastive"),
        evaluator=None if ev["path"] is None else str(ev["path"]),
        stage0=str(raw["stage0"]) if raw.get("stage0") else None, out=str(raw["out"]),
        max_frames=None if pr.get("max_frames") is None else _number(p, "protocol.max_frames", pr["max_frames"], integer=True, low=2),
        evalset_num=None if es.get("num") is None else _number(p, "evalset.num", es["num"], integer=True, low=1),
        evalset_seed=_number(p, "evalset.seed", es.get("seed", 0), integer=True),
        evalset_split=str(es.get("split", "test")),
        steps=_number(p, "sampling.steps", sm.get("steps", 50), integer=True, low=1),
        w_t=_number(p, "sampling.w_t", sm.get("w_t", 2.5), low=0.0),
        batch_size=_number(p, "sampling.batch_size", sm.get("batch_size", 64), integer=True, low=1),
        sampler=_choice(p, "sampling.sampler", sm.get("sampler", "ddim"), SAMPLERS),
        precision=_precision(p, sm),
        w_s=_weights(p, "w_s", raw.get("w_s", list(DEFAULT_W_S))),
        replications=_number(p, "protocol.replications", pr.get("replications", 20), integer=True, low=1),
        num_samples=_number(p, "protocol.num_samples", pr.get("num_samples", 1000), integer=True, low=32),
        seed=_number(p, "protocol.seed", pr.get("seed", 0), integer=True),
        diversity_pairs=_number(p, "protocol.diversity_pairs", pr.get("diversity_pairs", 300), integer=True, low=1),
        sceneadapt=sc.get("sceneadapt"), scene_extra=_extra_rows(p, "scene.extra", sc.get("extra")),
        keyframe_stride=_number(p, "inbetween.keyframe_stride", ib.get("keyframe_stride", 20), integer=True, low=1),
        imputation=bool(ib.get("imputation", True)), lora=ib.get("lora"), cakey=ib.get("cakey"),
        inbetween_extra=_extra_rows(p, "inbetween.extra", ib.get("extra")),
        scene_inbetween=bool(sib.get("enabled", True)),
        scene_keyframe_stride=_number(p, "scene_inbetween.keyframe_stride", sib.get("keyframe_stride", 40), integer=True, low=1),
        scene_split=str(sib.get("split", "test")),
        scene_clip_stride=None if sib.get("clip_stride") is None else _number(p, "scene_inbetween.clip_stride", sib["clip_stride"], integer=True, low=1),
        scene_w_s=_number(p, "scene_inbetween.w_s", sib.get("w_s", 1.0), low=0.0),
        real_motion=real_motion,
        save_joints=bool(raw.get("save_joints", False)),
    )
    return recipe


def check_files(recipe: EvalRecipe, recipe_path: str | Path) -> None:
    """Every required file must exist before any model is loaded (one line naming the first missing)."""
    for key, f in recipe.required_files():
        if not Path(f).exists():
            raise InputError(f, f"not found (recipe {recipe_path}, {key})")
    for key, d in (("data.humanml3d", recipe.humanml3d), ("data.trumans", recipe.trumans)):
        if not Path(d).is_dir():
            raise InputError(d, f"folder not found (recipe {recipe_path}, {key})")
    if not (Path(recipe.trumans) / "Scene").is_dir():
        raise InputError(Path(recipe.trumans) / "Scene", f"folder not found: the world has no scenes (recipe {recipe_path}, data.trumans)")
