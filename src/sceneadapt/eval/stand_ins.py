"""The stand-in plan of ``sceneadapt evaluate --plan`` (:mod:`sceneadapt.eval.plan`), for a recipe whose files are
absent (the paper recipe's placeholder paths): each absent model file replaced by an untrained stand-in of the
default architecture and of its row's kind, the rows that need the data switched off, and what sampling is
timed on instead of the data (synthetic batches of ``max_frames`` clips; for DNO, a stand-in room).
"""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any, Callable

import numpy as np
import torch

from sceneadapt.eval.rows import Role, Row

if TYPE_CHECKING:
    from sceneadapt.eval.recipe import EvalRecipe

STAND_IN_BATCH, STAND_IN_STEPS = 2, 5  # clips and (at most) steps the stand-ins are timed at
STAND_IN_ITERATIONS = 1  # DNO's iterations timed on stand-ins, scaled to the recipe's
# the roles of an extra scene row whose absent file gets a stand-in of its own kind (any other: SceneAdapt's)
SCENE_ROLE_STAND_INS = (Role.SINGLE_STAGE, Role.TRIPLET_CONTROLNET, Role.TRIPLET_SCENECO)


def stand_in_recipe(recipe: EvalRecipe, folder: Path, notes: list[str]) -> EvalRecipe:
    """``recipe`` with every absent model file replaced by an untrained stand-in of the default architecture
    (optional rows too: the plan counts the whole protocol), and the rows that need data switched off."""
    from sceneadapt.backbones import MDMConfig
    from sceneadapt.eval.recipe import StageCheckpoint
    from sceneadapt.stages import CondMDI, Inbetweening, SceneAware, TextToMotion
    from sceneadapt.stages.checkpoint import write_checkpoint

    def have(path) -> bool:
        return bool(path) and Path(path).exists()

    torch.manual_seed(0)
    absent: list[str] = []
    if not have(recipe.stage0):
        absent.append("stage0")
    stage0 = recipe.stage0 if have(recipe.stage0) else str(write_checkpoint(
        TextToMotion(text_encoder="hash:512", backbone=MDMConfig()), folder / "stage0.ckpt"))
    # each stand-in as its file's recipe trains it: Stage 2 on CaKey, the triplet baselines on the bare Stage 0
    # with the scene clips' captions (recipes/baseline_*.yaml), CondMDI the whole network (a stage checkpoint)
    builders = {
        "lora": lambda f: Inbetweening(base_ckpt=stage0, adapter="lora").save_adapter_file(f),
        "cakey": lambda f: Inbetweening(base_ckpt=stage0, adapter="cakey").save_adapter_file(f),
        "sceneadapt": lambda f: SceneAware(base_ckpt=stage0, adapters=stand_in("cakey")).save_adapter_file(f),
        Role.SINGLE_STAGE: lambda f: SceneAware(base_ckpt=stage0, adapters=None).save_adapter_file(f),
        Role.TRIPLET_CONTROLNET: lambda f: SceneAware(base_ckpt=stage0, adapter="controlnet",
                                                      scene_text=True).save_adapter_file(f),
        Role.TRIPLET_SCENECO: lambda f: SceneAware(base_ckpt=stage0, scene_text=True).save_adapter_file(f),
        Role.CONDMDI: lambda f: write_checkpoint(CondMDI(base_ckpt=stage0), f),
    }
    made: dict[str, str] = {}

    def stand_in(kind: str) -> str:
        if kind not in made:
            made[kind] = str(builders[kind](folder / (f"{kind}.ckpt" if kind == Role.CONDMDI else f"{kind}.safetensors")))
        return made[kind]

    def swap(key: str, path, kind: str):
        """``path``, or (absent) the stand-in of ``kind``, noted under ``key``; None stays None (no row)."""
        if not path or have(path):
            return path
        absent.append(key if key.endswith(kind) else f"{key} ({kind})")
        return stand_in(kind)

    def extra(rows, default: str, roles: tuple[str, ...] = ()):
        return [dataclasses.replace(x, adapters=swap(f"extra row {x.name!r}", x.adapters, x.role if x.role in roles else default),
                                    optional=False) for x in rows]

    sc, ib = recipe.scene, recipe.inbetween
    scene = dataclasses.replace(sc, sceneadapt=swap("scene.sceneadapt", sc.sceneadapt, "sceneadapt"),
                                extra=extra(sc.extra, "sceneadapt", SCENE_ROLE_STAND_INS))
    cm = ib.condmdi
    condmdi = None if cm is None else StageCheckpoint(swap("inbetween.condmdi", cm.path, Role.CONDMDI), cm.optional)
    inbetween = dataclasses.replace(ib, lora=swap("inbetween.lora", ib.lora, "lora"), cakey=swap("inbetween.cakey", ib.cakey, "cakey"),
                                    condmdi=condmdi, extra=extra(ib.extra, "cakey"))
    if absent:
        notes.append(f"absent, planned with untrained stand-ins of the default architecture: {', '.join(absent)}")
    notes.append("sampling alone is timed (the data is not read): scoring, the real rows, Table 4, the probes, "
                 "loading and the report are not in the estimate; clips assumed max_frames long (an upper bound)")
    if recipe.dno.enabled:
        notes.append(f"DNO timed at {min(recipe.dno.iterations, STAND_IN_ITERATIONS)} iteration(s) in a stand-in room and "
                     f"scaled to {recipe.dno.iterations} (an iteration about three sampling runs)")
    steps = min(recipe.sampling.steps, STAND_IN_STEPS)  # sampled at a few steps, scaled per step
    return dataclasses.replace(recipe, stage0=stage0, scene=scene, inbetween=inbetween, real_motion=False,
                               sampling=dataclasses.replace(recipe.sampling, steps=steps),
                               scene_inbetween=dataclasses.replace(recipe.scene_inbetween, enabled=False),
                               probes=dataclasses.replace(recipe.probes, enabled=False))


def stand_in_data(ev: Any) -> None:
    """``ev``'s evaluation set as the stand-in plan assumes it (no data read): ``evalset.num`` entries (or
    ``num_samples``), each ``max_frames`` long, every one in the stand-in room."""
    recipe = ev.recipe
    n = recipe.evalset.num or recipe.protocol.num_samples
    entry, ev.scenes = _stand_in_room(ev.device)
    ev.real = SimpleNamespace(entries=[entry] * n, lengths=np.full(n, int(ev.stage0.max_frames)), dropped=0)


def synthetic_batch(ev: Any, row: Row, chunk: np.ndarray, seeds: list[int]) -> dict:
    """A batch of ``len(chunk)`` clips of the assumed length for ``row`` (no data read): null text, empty grids."""
    from sceneadapt.datamodules.batch import sample_keyframe_mask

    B, T = len(chunk), int(ev.real.lengths[chunk].max())
    lengths = torch.full((B,), T, dtype=torch.long)
    batch = {"text": torch.zeros(B, ev.stage0.text_dim), "lengths": lengths, "seed": seeds, "chunk": chunk}
    if row.table == "scene" and row.role not in (Role.STAGE0, Role.DNO):  # DNO: Stage 0's model, its rooms by entry
        batch["grids"] = {row.model.grid_spec: torch.zeros(B, 1, *row.model.grid_spec.shape)}
    if row.table == "inbetween":
        batch["keyframes"] = torch.zeros(B, T, 263)
        batch["key_mask"] = sample_keyframe_mask(lengths, T, ev.recipe.inbetween.keyframe_stride, torch.Generator().manual_seed(0))
    return batch


def short_dno(ev: Any) -> tuple[Callable[[dict], torch.Tensor], float]:
    """The DNO row's ``sample`` at :data:`STAND_IN_ITERATIONS` iterations (its sampler is DDIM at ``dno.ddim_steps``
    whatever the stand-in steps) and the factor to the recipe's iterations: each about three sampling runs (forward
    and backward), plus the final run, as :func:`~sceneadapt.eval.dno.dno_items` costs them."""
    from sceneadapt.eval.dno import dno_row

    spec = ev.recipe.dno
    k = min(spec.iterations, STAND_IN_ITERATIONS)
    view = copy.copy(ev)
    view.recipe = dataclasses.replace(ev.recipe, dno=dataclasses.replace(spec, iterations=k))
    return dno_row(view, ev.common).sample, (3 * spec.iterations + 1) / (3 * k + 1)


def _stand_in_room(device) -> tuple[SimpleNamespace, SimpleNamespace]:
    """An evaluation-set entry and scenes for the stand-in plan's DNO row (no data read): every entry at the
    middle of a 6 m × 6 m room holding one 1 m box, its SDF at 5 cm (a TRUMANS room's scale)."""
    from sceneadapt.scene.sdf import SDFGrid
    from sceneadapt.scene.voxel import OccupancyGrid

    occupancy = np.zeros((120, 40, 120), dtype=bool)
    occupancy[70:90, :20, 50:70] = True
    room = SDFGrid.from_occupancy(OccupancyGrid(occupancy, np.array([-3.0, 0.0, -3.0]), np.full(3, 0.05)), "solid").to(device)
    return SimpleNamespace(scene="stand-in room", x=0.0, z=0.0, heading=0.0), SimpleNamespace(sdf=lambda scene: room)
