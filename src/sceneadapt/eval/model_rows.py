"""An evaluation's method rows: every model its recipe names, loaded onto Stage 0 and wrapped as a
:class:`~sceneadapt.eval.rows.Row` whose ``sample`` takes a shard's batch. Table 1's rows (Stage 0, SceneAdapt
over the ``w_s`` sweep and its no-text scene-term rows, the extra scene rows, DNO), then Table 3's (imputation,
LoRA, CondMDI, CaKey, the extra inbetweening rows). An extra scene row's role, when the recipe does not give
it, is what its adapter file's records tell (trained on triplets, without CaKey, on the class token, at a
sparser keyframe stride than SceneAdapt's).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from sceneadapt.adapters import read_adapter_config
from sceneadapt.diffusion.samplers import SamplingOptions
from sceneadapt.errors import InputError
from sceneadapt.eval.dno import dno_row
from sceneadapt.eval.rows import MethodRow, Role, Row
from sceneadapt.stages import Inbetweening, SceneAware
from sceneadapt.stages.common import Conditions
from sceneadapt.stages.condmdi import load_condmdi


def add_model_rows(ev: Any, common: dict[str, Any]) -> None:
    """Fill ``ev.scene_rows`` and ``ev.inbetween_rows`` of an :class:`~sceneadapt.eval.runner.Evaluation` whose
    Stage 0 model is loaded (``ev.stage0``), each row sampling with ``common`` (the options every generated row
    shares); ``ev.grid_spec`` becomes the SceneAdapt model's."""
    r, s0 = ev.recipe, ev.stage0
    ev.scene_rows = [Row(
        "MDM (Stage 0)", Role.STAGE0, "scene", s0, source=r.stage0,
        sample=lambda b: s0.sample(Conditions(text_emb=b["text"]), b["lengths"],
                                   SamplingOptions(w_t=r.sampling.w_t, seed=b["seed"], **common)))]
    main_stride = None
    for m in r.scene_methods():
        if _absent(ev, m):
            continue
        role = m.role
        config = read_adapter_config(m.source)
        stride = config.get("training", {}).get("keyframe_stride")
        if role == Role.SCENEADAPT:
            main_stride = stride
        elif role == Role.SCENE_EXTRA:
            if (config.get("training") or {}).get("scene_text"):  # trained on triplets (Table 1's feed-forward rows)
                role = Role.TRIPLET_CONTROLNET if "controlnet" in config["kinds"] else Role.TRIPLET_SCENECO
            elif "cakey" not in config["kinds"]:
                role = Role.SINGLE_STAGE  # SceneCo trained on the bare Stage 0 model: the "w/o inbetweening" ablation
            elif config["configs"].get("sceneco", {}).get("scene_tokens") == "class":
                role = Role.CLASS_TOKEN  # Table 5: the class token instead of the patch tokens
            elif stride is not None and main_stride is not None and stride > main_stride:
                role = Role.SPARSE_STRIDE  # the stride ablation: sparser Stage 2 keyframes
        model = SceneAware.from_adapter_file(r.stage0, m.source).to(ev.device)
        if role == Role.SCENEADAPT:
            ev.grid_spec = model.grid_spec
        triplet = role in (Role.TRIPLET_CONTROLNET, Role.TRIPLET_SCENECO)  # text guidance over text + scene: no w_s
        for w in m.w_s[:1] if triplet else m.w_s:
            name, row_w = (m.name, None) if triplet else (f"{m.name} (w_s = {w:g})", w)
            ev.scene_rows.append(Row(name, role, "scene", model, w_s=row_w, source=m.source,
                                       sample=_scene_sampler(model, w, common, r.sampling.w_t)))
        if role == Role.SCENEADAPT and r.scene.scene_term:  # the scene term's two ends, no text (recipe.SceneRows)
            no_interval = {**common, "guidance_interval": None}  # outside an interval the text term would run alone
            for name, term, w in (("D(∅,∅)", Role.SCENE_TERM_NULL, 0.0), ("D(∅,S)", Role.SCENE_TERM, 1.0),
                                  ("D(∅,S′), another room's grid", Role.SCENE_TERM_OTHER, 1.0)):
                ev.scene_rows.append(Row(f"{m.name}, no text: {name}", term, "scene", model, source=m.source,
                                           sample=_scene_sampler(model, w, no_interval, 0.0)))
    if r.dno.enabled:  # last of Table 1's rows: no other row's index moves with it
        ev.scene_rows.append(dno_row(ev, common))
    if r.inbetween.imputation:
        ev.inbetween_rows.append(Row("MDM (imputation)", Role.IMPUTATION, "inbetween", s0, source=r.stage0,
                                       sample=lambda b: s0.sample(
                                           Conditions(text_emb=torch.zeros_like(b["text"]), keyframes=b["keyframes"],
                                                      key_mask=b["key_mask"]),
                                           b["lengths"], SamplingOptions(w_t=1.0, seed=b["seed"], **common))))
    for m in r.inbetween_methods():
        if _absent(ev, m):
            continue
        if m.role == Role.CONDMDI:  # the whole fine-tuned network: a stage checkpoint, not an adapter file
            model = load_condmdi(m.source, s0).to(ev.device)
            ev.inbetween_rows.append(Row(m.name, m.role, "inbetween", model, source=m.source,
                                           sample=_inbetween_sampler(model, common)))
            continue
        config = read_adapter_config(m.source)
        if m.kinds and tuple(config["kinds"]) != m.kinds:
            raise InputError(m.source, f"holds adapters {config['kinds']}; the recipe's inbetween.{m.role} needs a "
                                       f"Stage 1 {m.role} adapter file")
        role = m.role
        if role == Role.INBETWEEN_EXTRA and config["kinds"] == ["cakey"] and not config["configs"]["cakey"].get("sparse", True):
            role = Role.CAKEY_DENSE
        model = Inbetweening.from_adapter_file(r.stage0, m.source).to(ev.device)
        ev.inbetween_rows.append(Row(m.name, role, "inbetween", model, source=m.source,
                                       sample=_inbetween_sampler(model, common)))


def _absent(ev: Any, m: MethodRow) -> bool:
    """An optional row whose file is absent is noted and left out (a required one was checked before)."""
    if m.optional and not Path(m.source).exists():
        ev.notes.append(f"{m.name}: not evaluated ({m.source} is absent).")
        return True
    return False


def _scene_sampler(model, w: float, common: dict, w_t: float):
    return lambda b: model.sample(Conditions(text_emb=b["text"], scene=b["grids"][model.grid_spec]), b["lengths"],
                                  SamplingOptions(w_t=w_t, w_s=w, seed=b["seed"], **common))


def _inbetween_sampler(model, common: dict):
    return lambda b: model.sample(Conditions(keyframes=b["keyframes"], key_mask=b["key_mask"]), b["lengths"],
                                  SamplingOptions(seed=b["seed"], **common))
