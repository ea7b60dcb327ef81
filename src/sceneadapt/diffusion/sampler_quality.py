"""The sampler quality table, and the default sampling it gives.

``benchmarks/bench_sampler_quality.py --write`` measures sample quality (FID, R-P@3, CFR, keyframe MJPE, each
a mean and a 95% interval) per method row for each sampler × spacing × step count, through the evaluation
protocol, and writes it here as ``sampler_quality.json``. A setting **matches** the table's reference
(the paper's sampling, DDIM at 50 uniform steps) when, on every row it was measured on, FID and R-P@3 lie
inside the reference row's interval and CFR and keyframe MJPE are not above its upper bound
(:func:`row_matches`). The default of every sampling entry point (``SamplingOptions``, ``sceneadapt
generate``, the pipeline, the evaluation recipe) is the matching setting with the fewest steps, ties going
to the lower mean FID (:func:`default_sampling`); docs/sampling.md, "Defaults, and why".

The file::

    {"format": "sceneadapt-sampler-quality", "version": 1,
     "reference": {"sampler": "ddim", "spacing": "uniform", "steps": 50},
     "source": {"command": ..., "measured": ..., ...},          # where the numbers come from
     "rows": [{"method": "MDM (Stage 0)", "sampler": "dpm++2m", "spacing": "karras", "steps": 10,
               "metrics": {"fid": {"mean": m, "ci": c}, "rp3": ..., "cfr": ...}}, ...]}
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

from sceneadapt.diffusion.sampler_names import check_sampler, check_steps
from sceneadapt.diffusion.schedule import check_spacing
from sceneadapt.errors import InputError

PACKAGED_TABLE = Path(__file__).with_name("sampler_quality.json")
TABLE_FORMAT = "sceneadapt-sampler-quality"
MATCH_WITHIN = ("fid", "rp3")  # inside the reference's 95% interval
MATCH_NOT_WORSE = ("cfr", "mjpe_key")  # not above the reference's upper bound (mean + interval)
METRIC_KEYS = MATCH_WITHIN + MATCH_NOT_WORSE


@dataclass(frozen=True)
class SamplingChoice:
    """A sampling setting: ``steps`` respaced steps of ``sampler`` placed by ``spacing``."""

    sampler: str
    spacing: str
    steps: int

    def __str__(self) -> str:
        return f"{self.sampler}, {self.steps} {self.spacing} steps"


PAPER_SAMPLING = SamplingChoice("ddim", "uniform", 50)
"""The paper's sampling (MDM's protocol: 50 DDIM steps, evenly spaced), the table's reference."""

CLI_OPTIONS = {"steps": "--steps", "sampler": "--sampler", "spacing": "--spacing", "paper": "--paper-sampling"}
"""The option each sampling setting is named by in an error (``sceneadapt generate``'s flags)."""


def _stat(row: Mapping, key: str) -> tuple[float, float] | None:
    s = (row.get("metrics") or {}).get(key)
    if s is None or s.get("mean") is None:
        return None
    return float(s["mean"]), float(s.get("ci") or 0.0)


def row_matches(row: Mapping, ref: Mapping) -> bool | None:
    """Whether one method row (``{"metrics": {key: {"mean", "ci"}}}``) matches the same row of the reference
    (module docstring); None when no metric is in both."""
    verdict = None
    for key in METRIC_KEYS:
        a, b = _stat(row, key), _stat(ref, key)
        if a is None or b is None:
            continue
        ok = abs(a[0] - b[0]) <= b[1] if key in MATCH_WITHIN else a[0] <= b[0] + b[1]
        verdict = ok if verdict is None else verdict and ok
    return verdict


def _setting(row: Mapping) -> SamplingChoice:
    return SamplingChoice(str(row["sampler"]), str(row["spacing"]), int(row["steps"]))


@dataclass(frozen=True)
class QualityTable:
    """A read sampler quality table: its ``reference`` setting, its method ``rows`` and their ``source``."""

    path: str
    reference: SamplingChoice
    rows: tuple[dict, ...]
    source: dict

    def settings(self) -> list[SamplingChoice]:
        """Every setting measured, in the table's order."""
        return list(dict.fromkeys(_setting(r) for r in self.rows))

    def matches(self, setting: SamplingChoice) -> bool:
        """True when every row of ``setting`` has a reference row and matches it (the reference itself: True)."""
        if setting == self.reference:
            return True
        ref = {r["method"]: r for r in self.rows if _setting(r) == self.reference}
        rows = [r for r in self.rows if _setting(r) == setting]
        return bool(rows) and all(r["method"] in ref and row_matches(r, ref[r["method"]]) for r in rows)

    def choice(self, sampler: str | None = None, spacing: str | None = None, asked_by: str = "the default") -> SamplingChoice:
        """The matching setting with the fewest steps (ties: the lower mean FID over its rows), among those of
        ``sampler`` and ``spacing`` when given; :class:`InputError` naming the table (and ``asked_by``, the option
        that asked) when it has none."""
        wanted = [s for s in self.settings() if sampler in (None, s.sampler) and spacing in (None, s.spacing)]
        what = " ".join(v for v in (sampler, spacing) if v)
        if not wanted:
            raise InputError(self.path, f"has no {what} row for {asked_by} to choose from "
                                        f"(it measures: {'; '.join(map(str, self.settings()))})")
        good = [s for s in wanted if self.matches(s)]
        if not good:
            raise InputError(self.path, f"none of its {what} settings matches {self.reference}, so {asked_by} has "
                                        f"nothing to choose (measured: {'; '.join(map(str, wanted))}); give the steps")
        return min(good, key=lambda s: (s.steps, self._mean_fid(s)))

    def _mean_fid(self, setting: SamplingChoice) -> float:
        fids = [st[0] for r in self.rows if _setting(r) == setting and (st := _stat(r, "fid")) is not None]
        return sum(fids) / len(fids) if fids else math.inf


def _fault(path: Path, fault: str) -> InputError:
    return InputError(path, f"not a sampler quality table: {fault}")


def _check_row(path: Path, i: int, row: Any) -> dict:
    if not isinstance(row, dict) or not isinstance(row.get("method"), str) or not row["method"]:
        raise _fault(path, f"rows[{i}] needs a method name")
    try:
        check_sampler(row.get("sampler"))
        check_steps(row.get("steps"))
        check_spacing(row.get("spacing"))
    except InputError as e:
        raise _fault(path, f"rows[{i}] ({row['method']}): {e}") from None
    metrics = row.get("metrics")
    if not isinstance(metrics, dict) or not metrics:
        raise _fault(path, f"rows[{i}] ({row['method']}) has no metrics")
    for key, s in metrics.items():
        values = [s.get("mean"), s.get("ci", 0.0)] if isinstance(s, dict) else [None]
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values):
            raise _fault(path, f"rows[{i}] ({row['method']}) metric {key!r} needs a finite mean and ci")
    return row


def read_quality_table(path: str | os.PathLike | None = None) -> QualityTable:
    """The table at ``path`` (None: the packaged one); any fault is one :class:`InputError` naming the file."""
    path = Path(PACKAGED_TABLE if path is None else path)
    if not path.is_file():
        raise InputError(path, "sampler quality table not found")
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise _fault(path, f"not readable JSON ({' '.join(str(e).split())[:120]})") from None
    if not isinstance(raw, dict) or raw.get("format") != TABLE_FORMAT:
        raise _fault(path, f"its \"format\" must be {TABLE_FORMAT!r}")
    if raw.get("version") != 1:
        raise _fault(path, f"version {raw.get('version')!r} (this sceneadapt reads version 1)")
    ref = raw.get("reference")
    try:
        reference = SamplingChoice(check_sampler(ref["sampler"]), check_spacing(ref["spacing"]), int(ref["steps"]))
    except (TypeError, KeyError, ValueError) as e:
        raise _fault(path, f"\"reference\" needs a sampler, spacing and steps ({e})") from None
    rows = raw.get("rows")
    if not isinstance(rows, list) or not rows:
        raise _fault(path, "\"rows\" must be a non-empty list")
    rows = tuple(_check_row(path, i, r) for i, r in enumerate(rows))
    if not any(_setting(r) == reference for r in rows):
        raise _fault(path, f"no row of its reference ({reference})")
    return QualityTable(str(path), reference, rows, dict(raw.get("source") or {}))


@lru_cache(maxsize=16)
def _cached_default(path: str, stamp: tuple[int, int]) -> SamplingChoice:
    return read_quality_table(path).choice()


def default_sampling(table: str | os.PathLike | None = None) -> SamplingChoice:
    """The default setting of ``table`` (None: the packaged one): the fewest-step setting that matches the
    reference (:meth:`QualityTable.choice`), read once per file version."""
    path = Path(PACKAGED_TABLE if table is None else table)
    try:
        st = path.stat()
    except OSError:
        return read_quality_table(path).choice()  # the one line saying why it cannot be read
    return _cached_default(str(path), (st.st_mtime_ns, st.st_size))


def resolve_sampling(steps: int | str | None = "auto", sampler: str | None = None, spacing: str | None = None, *,
                     paper: bool = False, table: str | os.PathLike | None = None, num_timesteps: int | None = None,
                     options: Mapping[str, str] = CLI_OPTIONS) -> SamplingChoice:
    """The setting a run samples with, checked (:class:`InputError` naming the option in ``options``).

    ``paper``: :data:`PAPER_SAMPLING` (none of ``steps``, ``sampler``, ``spacing`` given). ``steps`` ``"auto"``
    (or None): the table's fewest-step matching setting among those of ``sampler`` / ``spacing`` where given.
    An explicit step count keeps ``sampler`` and ``spacing`` where given and takes the table's default for the
    others. ``num_timesteps``: the model's schedule T, which no step count may exceed.
    """
    auto = steps is None or steps == "auto"
    if paper:
        given = [options[k] for k, v in (("steps", None if auto else steps), ("sampler", sampler), ("spacing", spacing))
                 if v is not None]
        if given:
            raise InputError(options["paper"], f"is DDIM at 50 uniform steps: give it or {'/'.join(given)}, not both")
        setting = PAPER_SAMPLING
    else:
        for key, value, check in (("sampler", sampler, check_sampler), ("spacing", spacing, check_spacing)):
            if value is not None:
                check(value, options[key])
        if auto:
            setting = read_quality_table(table).choice(sampler, spacing, f"{options['steps']} auto")
        else:
            if not isinstance(steps, int) or isinstance(steps, bool):
                raise InputError(options["steps"], f"must be a whole number of steps or auto, got {steps!r}")
            default = default_sampling(table)
            setting = SamplingChoice(sampler or default.sampler, spacing or default.spacing, steps)
    check_steps(setting.steps, num_timesteps, options["paper" if paper else "steps"], sampler=setting.sampler)
    return setting
