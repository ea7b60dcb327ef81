"""The evaluation's rows: the roles they play (the contract between the runner, the claims and the report),
the method rows a recipe asks for, and the rows an evaluation fills, as small typed records instead of tuples
read by position."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Callable

import torch

from sceneadapt.eval.scores import aggregate


class Role(StrEnum):
    """What a row is, as ``results.json`` and the claims name it (a ``str``: its value is the text written)."""

    REAL = "real"  # real-motion rows (Table 1)
    SHUFFLED = "shuffled"
    SHUFFLED_TIME = "shuffled_time"
    STAGE0 = "stage0"
    SCENEADAPT = "sceneadapt"
    SCENE_EXTRA = "scene_extra"
    SINGLE_STAGE = "single_stage"
    CLASS_TOKEN = "class_token"  # SceneCo attending to the ViT's class token only (Table 5)
    SPARSE_STRIDE = "sparse_stride"  # SceneCo trained with sparser keyframes than SceneAdapt's (Fig. "keyframe strides")
    # the feed-forward baselines trained on text-scene-motion triplets (Table 1): MDM + ControlNet, MDM + SceneCo
    TRIPLET_CONTROLNET = "triplet_controlnet"
    TRIPLET_SCENECO = "triplet_sceneco"
    # SceneAdapt with no text (w_t = 0): D(∅,∅) and D(∅,S), the two ends of the scene guidance term. Not the
    # paper's rows: whether the scene-conditional model avoids the scene at all, which guidance presumes.
    SCENE_TERM_NULL = "scene_term_null"
    SCENE_TERM = "scene_term"
    # D(∅,S′): the same no-text sampling given another room's local grid (the entry's partner): how much of
    # D(∅,S)'s avoidance is *this* scene's geometry rather than what every scene grid says
    SCENE_TERM_OTHER = "scene_term_other"
    DNO = "dno"  # diffusion noise optimisation on Stage 0 against the entry's room (Table 1's optimisation baseline)
    GT = "gt"  # Table 3
    IMPUTATION = "imputation"
    LORA = "lora"
    CONDMDI = "condmdi"  # the whole MDM fine-tuned with keyframe input channels (Table 3's CondMDI)
    CAKEY = "cakey"
    CAKEY_DENSE = "cakey_dense"
    INBETWEEN_EXTRA = "inbetween_extra"
    SCENE_GT = "scene_gt"  # Table 4
    STAGE1 = "stage1"
    STAGE2 = "stage2"


@dataclass(frozen=True)
class MethodRow:
    """A generated row a recipe asks for: its display ``name``, ``role``, the adapter file it comes from
    (``source``), the scene guidance weights to run it at (scene rows), whether an absent file only
    leaves it out (``optional``), and the adapter kinds the file must hold (``kinds``; None: any)."""

    name: str
    role: Role
    source: str
    w_s: tuple[float, ...] | None = None
    optional: bool = False
    kinds: tuple[str, ...] | None = None


@dataclass
class Row:
    """A row of an evaluation's tables: ``sample(batch) -> normalised global-root (B, T, 263)`` on ``model``
    (None for the real-motion rows), its per-replication metrics and sample files as they are filled."""

    name: str
    role: Role
    table: str  # "scene" | "inbetween" | "scene_inbetween"
    model: Any = None
    sample: Callable[[dict], torch.Tensor] | None = None
    w_s: float | None = None
    source: str | None = None
    per_rep: list[dict] = field(default_factory=list)
    files: list[dict] = field(default_factory=list)
    seconds: float = 0.0

    def result(self) -> dict[str, Any]:
        return {"name": self.name, "role": self.role, "w_s": self.w_s, "source": self.source,
                "metrics": aggregate(self.per_rep), "per_replication": self.per_rep, "files": self.files,
                "generate_s": round(self.seconds, 3)}
