"""The paper's claims (Tables 1, 3, 4) and the world's calibration, as a table of specifications
(:class:`~sceneadapt.eval.claim_spec.ClaimSpec`) checked against a run's rows by one function,
:func:`~sceneadapt.eval.claim_spec.evaluate_claim` (:mod:`sceneadapt.eval.claim_spec`: the tests and the
verdicts). Row names are the rows' roles (:class:`~sceneadapt.eval.rows.Role`), ``sceneadapt@W`` for the
SceneAdapt row at ``w_s = W``, ``single_stage@W``, ``class_token@W`` and ``sparse_stride@W``.
"""

from __future__ import annotations

from typing import Callable

from sceneadapt.eval.claim_spec import LABELS, ClaimSpec, Test, evaluate_claim, row_interval, row_mean
from sceneadapt.eval.rows import Role
from sceneadapt.eval.registry import RP_BATCH

CHANCE_RP3 = 3 / RP_BATCH
REAL_CFR_RANGE = (0.25, 0.40)  # real motion at the start poses: MDM's regime in TRUMANS (~0.30, Table 1)
MIN_GRID_COVERAGE = 0.95  # share of frames whose pelvis the local grid holds
KEY_MJPE_NEAR_ZERO = 0.05  # m: "keyframe MJPE near zero" (the paper's CaKey: 0.0018 m)
START_OFFSET_MAX = 0.05  # m: a generated clip's first pelvis this near its start pose (mean and p90)
ROOT_DRIFT = 0.2  # m: keyframe error this much above its root-relative part is a misplaced global root
DNO_SPEED_FACTOR = 20.0  # "orders of magnitude faster" (Table 1: DNO 333 s against SceneAdapt's 1.7 s per sample)


def _root_drift(rows: dict[str, dict]) -> str:
    """Why Table 4's collisions may not follow the scene: when the keyframes' pose lands (root-relative error
    small) but their global position does not, the whole clip is displaced, into geometry the scene cannot move."""
    parts = []
    for name, role in (("Stage 1", Role.STAGE1), ("Stage 2", Role.STAGE2)):
        key, local = row_mean(rows.get(role), "mjpe_key"), row_mean(rows.get(role), "mjpe_key_local")
        if key is not None and local is not None and key - local > ROOT_DRIFT:
            parts.append(f"{name} {key:.2f} m at keyframes but {local:.2f} m root-relative")
    if not parts:
        return ""
    return ("; both rows' keyframes land in pose but not in place (" + "; ".join(parts) + "): the whole clip is "
            "displaced globally (the keyframes' global root is not placed; benchmarks/RESULTS.md measures why per "
            "Stage 0 parameterisation), so where it collides is set by that offset as much as by the scene")


def _cakey_local(rows: dict[str, dict]) -> str:
    row = rows[Role.CAKEY]
    return f" (root-relative {row_interval(row, 'mjpe_key_local')} m)" if row_mean(row, "mjpe_key_local") is not None else ""


def _dense_extra(rows: dict[str, dict]) -> str:
    dense, cakey = rows[Role.CAKEY_DENSE], rows[Role.CAKEY]
    return "".join(f"; {LABELS[k]} {row_interval(dense, k)} vs {row_interval(cakey, k)}" for k in ("mjpe_all", "foot_skating")
                   if row_mean(dense, k) is not None and row_mean(cakey, k) is not None)


def _pair_extra(first: str, second: str, key: str, label: str, unit: str = "") -> Callable[[dict[str, dict]], str]:
    """A claim's note: one more metric of its two rows, ``first``'s beside ``second``'s, when both have it."""
    def note(rows: dict[str, dict]) -> str:
        a, b = rows[first], rows[second]
        if row_mean(a, key) is None or row_mean(b, key) is None:
            return ""
        return f"; {label} {a['name']} {row_interval(a, key)} vs {b['name']} {row_interval(b, key)}{unit}"
    return note


def _table4_extra(rows: dict[str, dict]) -> str:
    s1, s2 = rows[Role.STAGE1], rows[Role.STAGE2]
    return (f"; MJPE(all) {row_interval(s2, 'mjpe_all')} vs {row_interval(s1, 'mjpe_all')} m; MJPE(key) {row_interval(s2, 'mjpe_key')} vs "
            f"{row_interval(s1, 'mjpe_key')} m" + _root_drift(rows))


def _fid_extra(single: str, twin: str) -> Callable[[dict[str, dict]], str]:
    def note(rows: dict[str, dict]) -> str:
        a, b = rows[single], rows[twin]
        return f"; FID {row_interval(a, 'fid')} vs {row_interval(b, 'fid')}" if row_mean(a, "fid") is not None and row_mean(b, "fid") is not None else ""
    return note


def claim_table(sweep: list[float], single_stage: list[float], class_token: list[float] = (),
                sparse_stride: list[float] = ()) -> list[ClaimSpec]:
    """Every claim, in report order, for a run whose SceneAdapt rows sit at ``sweep`` (the w_s values,
    ascending) and whose single-stage, class-token and sparse-stride ablation rows at ``single_stage`` /
    ``class_token`` / ``sparse_stride``."""
    lo, hi = REAL_CFR_RANGE
    sa = [f"{Role.SCENEADAPT}@{w:g}" for w in sweep]
    high = [name for w, name in zip(sweep, sa) if w >= 0.5]
    grid = ", ".join(f"{w:g}" for w in sweep)
    specs = [
        ClaimSpec(f"The world measures collisions: real motion at the start poses collides on {lo:.0%}–{hi:.0%} of its "
                  "frames (MDM in TRUMANS rooms: ~30%, the paper's Table 1).", "CFR (real motion)", "in [0.25, 0.40]",
                  (Test("cfr", (Role.REAL,), "in", REAL_CFR_RANGE),), skip_if_absent=True),
        ClaimSpec("The world's furniture, not its walls alone, is what motion hits: at least a third of real motion's "
                  "colliding frames at the start poses touch a furniture piece.", "furniture share (real motion)", "≥ 1/3",
                  (Test("furniture_share", (Role.REAL,), ">=", 1 / 3),), skip_if_absent=True),
        ClaimSpec(f"The local scene grid holds the motion: ≥ {MIN_GRID_COVERAGE:.0%} of real-motion frames have the pelvis "
                  "inside it.", "grid coverage (real motion)", "≥ 0.95",
                  (Test("grid_coverage", (Role.REAL,), ">=", MIN_GRID_COVERAGE),), skip_if_absent=True),
        ClaimSpec(f"Generated motion starts at its start pose: the first frame's pelvis within {START_OFFSET_MAX * 100:.0f} cm "
                  "of the entry's start (mean and 90th percentile) in every generated row (the paper: the start pose is "
                  "the first frame's global position and rotation).", "start offset (m)",
                  f"mean and p90 ≤ {START_OFFSET_MAX:g} m",
                  tuple(Test(k, (name,), "<=", START_OFFSET_MAX) for name in (Role.STAGE0, *sa)
                        for k in ("start_offset", "start_offset_p90")),
                  skip_if_absent=True),
        ClaimSpec("The evaluator separates real motion: real R-P top-3 well above chance (≥ 3× the 3/32 chance) and "
                  "FID(real test vs real train) small next to FID(feature-shuffled real vs real train) (< 1/2 of it; with "
                  "few samples FID has a large small-sample floor, which the real row measures).", "R-P@3; FID ratio",
                  "R-P@3 ≥ 3 × 3/32; FID(real)/FID(shuffled) < 0.5",
                  (Test("rp3", (Role.REAL,), ">=", 3 * CHANCE_RP3), Test("fid", (Role.REAL, Role.SHUFFLED), "<", factor=0.5)),
                  skip_if_absent=True),
        ClaimSpec("The evaluator sees temporal order: frames shuffled in time raise FID (> 2× real's) and lower R-P top-3. "
                  "(Not a claim of the paper: it says how far FID can be trusted to see jitter.)", "FID, R-P@3",
                  "FID > 2 × real's; R-P@3 < real's",
                  (Test("fid", (Role.SHUFFLED_TIME, Role.REAL), ">", factor=2.0), Test("rp3", (Role.SHUFFLED_TIME, Role.REAL), "<")),
                  apart=(("rp3", Role.SHUFFLED_TIME, Role.REAL),), skip_if_absent=True),
        ClaimSpec(f"CFR, MMP and JCR fall as w_s rises{f' ({grid})' if grid else ''}.", "CFR, MMP, JCR over w_s",
                  "non-increasing, last < first",
                  tuple(Test(k, tuple(sa), "falls") for k in ("cfr", "mmp", "jcr")) if len(sa) >= 2 else (),
                  apart=tuple((k, sa[0], sa[-1]) for k in ("cfr", "mmp", "jcr")) if sa else (),
                  needs="No SceneAdapt sweep in this run."),
        ClaimSpec("SceneAdapt at w_s ≥ 0.5 collides less than Stage 0 (CFR).", "CFR", "< Stage 0's at every w_s ≥ 0.5",
                  tuple(Test("cfr", (name, Role.STAGE0), "<") for name in high),
                  apart=tuple(("cfr", name, Role.STAGE0) for name in high), needs="Needs Stage 0 and w_s ≥ 0.5 rows."),
        ClaimSpec("SceneAdapt at w_s = 0.5 keeps ≥ 90% of Stage 0's R-P top-3 while lowering CFR.", "R-P@3 ratio; CFR",
                  "R-P@3 ≥ 90% of Stage 0's; CFR < Stage 0's",
                  (Test("rp3", (f"{Role.SCENEADAPT}@0.5", Role.STAGE0), ">=", factor=0.9),
                   Test("cfr", (f"{Role.SCENEADAPT}@0.5", Role.STAGE0), "<")),
                  apart=(("cfr", f"{Role.SCENEADAPT}@0.5", Role.STAGE0),), needs="Needs Stage 0 and a w_s = 0.5 row."),
        ClaimSpec("Stage 0's R-P top-3 is close to real motion's (within 10%).", "R-P@3 ratio", "≥ 90% of real motion's",
                  (Test("rp3", (Role.STAGE0, Role.REAL), ">=", factor=0.9),), skip_if_absent=True),
    ]
    from_zero = len(sa) >= 2 and sweep[0] == 0
    specs += [
        ClaimSpec(f"Scene guidance halves collisions: CFR at the largest w_s{f' ({sweep[-1]:g})' if sweep else ''} is at most "
                  "half of w_s = 0's, 95% intervals apart (Table 1's shape).", "CFR ratio", "≤ 50% of w_s = 0's",
                  (Test("cfr", (sa[-1], sa[0]), "<=", factor=0.5),) if from_zero else (),
                  apart=(("cfr", sa[-1], sa[0]),) if from_zero else (), needs="Needs SceneAdapt rows at w_s = 0 and above."),
        ClaimSpec("The scene-conditional model avoids the scene: with no text, SceneAdapt's D(∅,S) collides less than its "
                  "D(∅,∅), 95% intervals apart. (Not a claim of the paper: scene guidance adds w_s (D(∅,S) − D(∅,∅)), "
                  "so without this no w_s lowers CFR by steering around the scene.)", "CFR (no text)", "D(∅,S) < D(∅,∅)",
                  (Test("cfr", (Role.SCENE_TERM, Role.SCENE_TERM_NULL), "<"),),
                  apart=(("cfr", Role.SCENE_TERM, Role.SCENE_TERM_NULL),), skip_if_absent=True),
        ClaimSpec("The scene-conditional model reads this scene: with no text, SceneAdapt's D(∅,S) collides less than "
                  "D(∅,S′), the same sampling given another room's grid, 95% intervals apart. (Not a claim of the paper: "
                  "what D(∅,S′) avoids as well comes from what every scene grid says, e.g. how scene clips move, not from "
                  "this room's furniture.)", "CFR (no text)", "D(∅,S) < D(∅,S′)",
                  (Test("cfr", (Role.SCENE_TERM, Role.SCENE_TERM_OTHER), "<"),),
                  apart=(("cfr", Role.SCENE_TERM, Role.SCENE_TERM_OTHER),), skip_if_absent=True),
        ClaimSpec("SceneAdapt at w_s = 0 keeps Stage 0's R-P top-3 (not below its 95% interval).", "R-P@3",
                  "≥ Stage 0's mean − its interval", (Test("rp3", (sa[0], Role.STAGE0), "keeps"),) if sweep and sweep[0] == 0 else (),
                  needs="Needs Stage 0 and a w_s = 0 row."),
    ]
    for w in single_stage:
        single, twin = f"{Role.SINGLE_STAGE}@{w:g}", f"{Role.SCENEADAPT}@{w:g}"
        specs.append(ClaimSpec(
            f"Without Stage 1 (single-stage SceneCo) text-to-motion degrades: lower R-P top-3 than SceneAdapt at "
            f"w_s = {w:g} (Table 6).", "R-P@3", "< SceneAdapt's",
            (Test("rp3", (single, twin), "<"),), apart=(("rp3", single, twin),), skip_if_absent=True,
            note=_fid_extra(single, twin)))
    for w in class_token:
        cls, twin = f"{Role.CLASS_TOKEN}@{w:g}", f"{Role.SCENEADAPT}@{w:g}"
        specs.append(ClaimSpec(
            f"SceneCo's patch tokens beat the ViT's class token on collisions at w_s = {w:g} (Table 5).", "CFR",
            "patch < class token", (Test("cfr", (twin, cls), "<"),), apart=(("cfr", twin, cls),), skip_if_absent=True))
    for w in sparse_stride:
        sparse, twin = f"{Role.SPARSE_STRIDE}@{w:g}", f"{Role.SCENEADAPT}@{w:g}"
        specs.append(ClaimSpec(
            f"Sparser Stage 2 keyframes do not hurt collisions: SceneCo trained with a sparser keyframe stride collides "
            f"no more than SceneAdapt at w_s = {w:g} (Fig. \"keyframe strides\").", "CFR",
            "≤ SceneAdapt's mean + its interval", (Test("cfr", (sparse, twin), "keeps_below"),), skip_if_absent=True))
    specs += [
        ClaimSpec(f"CaKey beats imputation on MJPE(all) and keeps keyframe MJPE near zero (≤ {KEY_MJPE_NEAR_ZERO} m).",
                  "MJPE all; MJPE key", "all: < imputation's; key ≤ 0.05 m",
                  (Test("mjpe_all", (Role.CAKEY, Role.IMPUTATION), "<"), Test("mjpe_key", (Role.CAKEY,), "<=", KEY_MJPE_NEAR_ZERO)),
                  apart=(("mjpe_all", Role.CAKEY, Role.IMPUTATION),), needs="Needs the imputation and CaKey rows.",
                  note=_cakey_local),
        ClaimSpec("MDM + LoRA sits between imputation and CaKey on MJPE(all) (the paper's ordering).", "MJPE all",
                  "CaKey < LoRA < imputation",
                  (Test("mjpe_all", (Role.CAKEY, Role.LORA), "<"), Test("mjpe_all", (Role.LORA, Role.IMPUTATION), "<")),
                  apart=(("mjpe_all", Role.LORA, Role.IMPUTATION), ("mjpe_all", Role.LORA, Role.CAKEY)),
                  # which part of MJPE(all) orders them: the root-relative pose, or the root's path (the rest of the gap)
                  needs="Needs the three rows.", note=_pair_extra(Role.CAKEY, Role.LORA, "mjpe_all_local",
                                                                  "root-relative MJPE(all)", " m")),
        ClaimSpec("CaKey beats CondMDI (the whole MDM fine-tuned with keyframe input channels) on MJPE(all), "
                  "keyframe MJPE and FID (Table 3: 0.055 vs 0.296 m, 0.002 vs 0.280 m, 0.036 vs 0.356).",
                  "MJPE all; MJPE key; FID", "CaKey < CondMDI on each",
                  tuple(Test(k, (Role.CAKEY, Role.CONDMDI), "<") for k in ("mjpe_all", "mjpe_key", "fid")),
                  apart=tuple((k, Role.CAKEY, Role.CONDMDI) for k in ("mjpe_all", "mjpe_key", "fid")),
                  # what a sample costs each in the same run: the same steps, one denoiser term each
                  skip_if_absent=True, note=_pair_extra(Role.CAKEY, Role.CONDMDI, "seconds_per_sample", "s/sample")),
        ClaimSpec("Without sparse modulation (sparse=False) the motion degrades: higher FID or lower R-P top-3 than "
                  "CaKey.", "FID; R-P@3", "dense FID > CaKey's or dense R-P@3 < CaKey's",
                  (Test("fid", (Role.CAKEY_DENSE, Role.CAKEY), ">"), Test("rp3", (Role.CAKEY_DENSE, Role.CAKEY), "<")),
                  apart=(("fid", Role.CAKEY_DENSE, Role.CAKEY), ("rp3", Role.CAKEY_DENSE, Role.CAKEY)), any_of=True,
                  needs="No sparse=False CaKey ablation file in the recipe.", note=_dense_extra),
    ]
    return specs


# Table 1's feed-forward rows trained on triplets: (role, name, the paper's R-P@3 and CFR, SceneAdapt's it is set against)
TRIPLET_ROWS = ((Role.TRIPLET_CONTROLNET, "MDM + ControlNet", "0.365 at CFR 0.142 vs SceneAdapt's 0.588 at 0.136 (w_s = 1)"),
                (Role.TRIPLET_SCENECO, "MDM + SceneCo", "0.094 at CFR 0.050 vs SceneAdapt's 0.365 at 0.072 (w_s = 2)"))


def triplet_claims(scene_rows: list[dict]) -> list[ClaimSpec]:
    """One claim per triplet-trained row present: its R-P@3 below SceneAdapt's at matched or lower CFR. The
    SceneAdapt row compared is the sweep's best R-P@3 among those whose CFR is not above the triplet row's
    interval top; when none is, the least colliding one (whose CFR test then fails: not reproduced)."""
    sweep = [r for r in scene_rows if r["role"] == Role.SCENEADAPT and None not in (row_mean(r, "cfr"), row_mean(r, "rp3"))]
    specs = []
    for role, name, paper in TRIPLET_ROWS:
        row = next((r for r in scene_rows if r["role"] == role), None)
        if row is None:
            continue
        top = None if row_mean(row, "cfr") is None else row_mean(row, "cfr") + row["metrics"]["cfr"]["ci"]
        matched = [r for r in sweep if top is not None and row_mean(r, "cfr") <= top]
        twin = max(matched, key=lambda r: row_mean(r, "rp3")) if matched else min(sweep, key=lambda r: row_mean(r, "cfr"), default=None)
        twin_name = f"{Role.SCENEADAPT}@{twin['w_s']:g}" if twin is not None else Role.SCENEADAPT
        at = f" (w_s = {twin['w_s']:g})" if twin is not None else ""
        specs.append(ClaimSpec(
            f"{name} trained on text–scene–motion triplets (no Stage 1, no prior loss) has a lower R-P top-3 than "
            f"SceneAdapt at matched or lower CFR{at} (Table 1: {paper}).", "R-P@3; CFR", "R-P@3 < SceneAdapt's; SceneAdapt's CFR ≤ its mean + interval",
            (Test("rp3", (role, twin_name), "<"), Test("cfr", (twin_name, role), "keeps_below")),
            apart=(("rp3", role, twin_name),), needs="Needs the SceneAdapt sweep and the row's metrics.",
            note=_fid_extra(role, twin_name)))
    return specs


DNO = ClaimSpec(f"DNO, noise optimisation on Stage 0 (Table 1), buys collisions with text and time: CFR at most half of "
                "Stage 0's, R-P top-3 below SceneAdapt's at w_s = 0.5, and SceneAdapt at w_s = 0.5 at least "
                f"{DNO_SPEED_FACTOR:g}× faster per sample (its row's entries are a subset of the others').",
                "CFR ratio; R-P@3; s/sample ratio",
                f"CFR ≤ 50% of Stage 0's; R-P@3 < SceneAdapt's; s/sample ≥ {DNO_SPEED_FACTOR:g} × SceneAdapt's",
                (Test("cfr", (Role.DNO, Role.STAGE0), "<=", factor=0.5),
                 Test("rp3", (Role.DNO, f"{Role.SCENEADAPT}@0.5"), "<"),
                 Test("seconds_per_sample", (Role.DNO, f"{Role.SCENEADAPT}@0.5"), ">=", factor=DNO_SPEED_FACTOR)),
                apart=(("cfr", Role.DNO, Role.STAGE0), ("rp3", Role.DNO, f"{Role.SCENEADAPT}@0.5")),
                needs="Needs the DNO, Stage 0 and SceneAdapt w_s = 0.5 rows, and ≥ 32 DNO entries for R-precision.")


TABLE4 = ClaimSpec("Scene-aware inbetweening (Table 4): Stage 2 collides less than Stage 1 on scene clips at the Stage 2 "
                   "keyframe stride, 95% intervals apart.", "CFR (Table 4)", "Stage 2 < Stage 1",
                   (Test("cfr", (Role.STAGE2, Role.STAGE1), "<"),), apart=(("cfr", Role.STAGE2, Role.STAGE1),),
                   needs="Needs a Stage 1 CaKey file and a SceneAdapt file (and TRUMANS clips in the split).",
                   note=_table4_extra)


PROBE_CLAIMS = (
    ClaimSpec("The model detours around an obstacle it is shown: with a box on the straight line to a goal, at least half "
              "of the samples leave the line by more than 0.35 m and their box collisions fall to at most half of "
              "w_s = 0's; without the box at most 15% deviate.", "detour shares; box frames",
              "≥ 0.5 with the box; ≤ 0.15 without; box frames ≤ 50% of w_s = 0's",
              (Test("detour_with_box", ("probe_obstacle",), ">=", 0.5),
               Test("detour_without_box", ("probe_obstacle",), "<=", 0.15),
               Test("box_frames_ratio", ("probe_obstacle",), "<=", 0.5)), skip_if_absent=True),
    ClaimSpec("The detour side follows the obstacle: with the box shifted to either side of the line, the motion passes "
              "on the open side in both.", "share of paired samples", "≥ 0.75",
              (Test("open_side", ("probe_obstacle",), ">=", 0.75),), skip_if_absent=True),
    ClaimSpec("The motion turns with the room: with the grid turned 180° about the start (same seeds), the direction of "
              "travel turns by more than 90°.", "share of moving pairs", "≥ 0.7",
              (Test("turned_over_90", ("probe_turned_room",), ">=", 0.7),), skip_if_absent=True),
    ClaimSpec("The model avoids the furniture it is shown: with the furniture in the grid, fewer frames collide with "
              "furniture than with a walls-only grid of the same room (same seeds; paired per-clip share, its 95% "
              "interval below 0).", "paired furniture-frame share", "mean + 95% interval < 0",
              (Test("furniture_diff_upper", ("probe_furniture_only",), "<", 0.0),), skip_if_absent=True),
    ClaimSpec("This room, not any room: D(∅,S) collides less than D(∅,S′) entry by entry (the paired difference of "
              "per-clip CFR, its 95% interval below 0).", "paired CFR difference", "mean + 95% interval < 0",
              (Test("cfr_diff_upper", ("probe_other_room",), "<", 0.0),), skip_if_absent=True),
)


def named_rows(rows: list[dict]) -> dict[str, dict]:
    """Rows by role (the first of each), and the w_s-indexed ones as ``role@w``."""
    out: dict[str, dict] = {}
    for r in rows:
        out.setdefault(r["role"], r)
        if r.get("w_s") is not None:
            out.setdefault(f"{r['role']}@{r['w_s']:g}", r)
    return out


def check_claims(scene_rows: list[dict], inbetween_rows: list[dict],
                 scene_inbetween_rows: list[dict] = (), probe_rows: list[dict] = ()) -> list[dict[str, str]]:
    """The claims table of a run: :func:`evaluate_claim` over :func:`claim_table` (and Table 4's claim when
    the run has Table 4, the probes' when it ran them)."""
    rows = named_rows([*scene_rows, *inbetween_rows, *scene_inbetween_rows, *probe_rows])
    sweep = sorted(r["w_s"] for r in scene_rows if r["role"] == Role.SCENEADAPT)
    def twinned(role: str) -> list[float]:  # the ablation's w_s values that have a SceneAdapt row to compare with
        return [r["w_s"] for r in scene_rows if r["role"] == role and f"{Role.SCENEADAPT}@{r['w_s']:g}" in rows]

    specs = claim_table(sweep, twinned(Role.SINGLE_STAGE), twinned(Role.CLASS_TOKEN), twinned(Role.SPARSE_STRIDE))
    specs += triplet_claims(scene_rows)
    specs += [DNO] if Role.DNO in rows else []
    specs += [TABLE4] if scene_inbetween_rows else []
    specs += PROBE_CLAIMS
    return [c for c in (evaluate_claim(s, rows) for s in specs) if c is not None]
