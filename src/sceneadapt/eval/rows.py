"""The evaluation's rows: the roles they play (the contract between the runner, the claims and the report)
and the method rows a recipe asks for, as small typed records instead of tuples read by position."""

from __future__ import annotations

from dataclasses import dataclass


class Role:
    """What a row is, as ``results.json`` and the claims name it."""

    REAL, SHUFFLED, SHUFFLED_TIME = "real", "shuffled", "shuffled_time"  # real-motion rows (Table 1)
    STAGE0, SCENEADAPT, SCENE_EXTRA, SINGLE_STAGE = "stage0", "sceneadapt", "scene_extra", "single_stage"
    CLASS_TOKEN = "class_token"  # SceneCo attending to the ViT's class token only (Table 5)
    SPARSE_STRIDE = "sparse_stride"  # SceneCo trained with sparser keyframes than SceneAdapt's (Fig. "keyframe strides")
    # SceneAdapt with no text (w_t = 0): D(∅,∅) and D(∅,S), the two ends of the scene guidance term. Not the
    # paper's rows: whether the scene-conditional model avoids the scene at all, which guidance presumes.
    SCENE_TERM_NULL, SCENE_TERM = "scene_term_null", "scene_term"
    # D(∅,S′): the same no-text sampling given another room's local grid (the entry's partner): how much of
    # D(∅,S)'s avoidance is *this* scene's geometry rather than what every scene grid says
    SCENE_TERM_OTHER = "scene_term_other"
    GT, IMPUTATION, LORA, CAKEY, CAKEY_DENSE, INBETWEEN_EXTRA = "gt", "imputation", "lora", "cakey", "cakey_dense", "inbetween_extra"
    SCENE_GT, STAGE1, STAGE2 = "scene_gt", "stage1", "stage2"  # Table 4


@dataclass(frozen=True)
class MethodRow:
    """A generated row a recipe asks for: its display ``name``, ``role``, the adapter file it comes from
    (``source``), the scene guidance weights to run it at (scene rows), whether an absent file only
    leaves it out (``optional``), and the adapter kinds the file must hold (``kinds``; None: any)."""

    name: str
    role: str
    source: str
    w_s: tuple[float, ...] | None = None
    optional: bool = False
    kinds: tuple[str, ...] | None = None
