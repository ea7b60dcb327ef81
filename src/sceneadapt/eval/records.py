"""Shard records and the manifest that says which evaluation they belong to: what makes an evaluation resumable.

Each finished shard (:class:`~sceneadapt.eval.shard.WorkItem`) is one safetensors file under
``<out>/shards/``, written atomically (a temporary file renamed into place) the moment it finishes: its
per-sample arrays under ``<part>/<name>`` (a part is one row's share of the shard), string arrays and JSON
results in the header's metadata, and a SHA-256 of every array, so a damaged file is refused by name instead
of read. Nothing is unpickled. ``manifest.json`` beside them records the resolved recipe (its ``out`` aside),
a fingerprint of every model file and of the evaluation set, and what the sampling resolved to on this
machine (precision, device type): a run that finds records checks it first, and stops, naming each
difference, when the recipe, a checkpoint or the resolved sampling changed since they were written.

The dataset folders are not fingerprinted (a release is large and read-only); the evaluation set, which
fixes every entry, is.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sceneadapt.errors import InputError
from sceneadapt.io import atomic_write

FORMAT, VERSION = "sceneadapt-shard", 1
MANIFEST = "manifest.json"
Parts = dict[str, dict[str, np.ndarray]]
_BIG = 16 << 20  # files of a folder above this are fingerprinted by size and their first and last MiB


def fingerprint(path: str | Path) -> str:
    """``sha256:<hex>`` of a file's bytes, or of a folder's files (relative names, sizes, contents; files
    over 16 MiB by their first and last MiB); ``absent`` when nothing is there."""
    path = Path(path)
    h = hashlib.sha256()
    if path.is_file():
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    elif path.is_dir():
        for p in sorted(q for q in path.rglob("*") if q.is_file()):
            size = p.stat().st_size
            h.update(f"{p.relative_to(path)}\0{size}\0".encode())
            with open(p, "rb") as f:
                if size <= _BIG:
                    h.update(f.read())
                else:
                    h.update(f.read(1 << 20))
                    f.seek(-(1 << 20), 2)
                    h.update(f.read())
    else:
        return "absent"
    return "sha256:" + h.hexdigest()


def _flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, dict):
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: d}


@dataclass(frozen=True)
class Manifest:
    """What a set of shard records was computed from: ``recipe`` (the resolved recipe without ``out``),
    ``files`` (recipe key → ``{path, fingerprint}``) and ``resolved`` (e.g. ``precision: bf16``, ``device: cpu``)."""

    recipe: dict
    files: dict
    resolved: dict

    def to_dict(self) -> dict:
        return {"format": f"{FORMAT}-manifest", "version": VERSION, "recipe": self.recipe, "files": self.files,
                "resolved": self.resolved}

    @classmethod
    def from_dict(cls, d: dict) -> "Manifest":
        return cls(d["recipe"], d["files"], d["resolved"])

    @property
    def digest(self) -> str:
        """A short hash every record carries, so a record from another manifest is told apart."""
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:16]

    def changes(self, now: "Manifest") -> list[str]:
        """What differs from ``now``, one phrase each (empty: the same evaluation)."""
        out = []
        then_r, now_r = _flatten(self.recipe), _flatten(now.recipe)
        for k in sorted(set(then_r) | set(now_r)):
            if then_r.get(k) != now_r.get(k):
                out.append(f"{k} {json.dumps(then_r.get(k))} → {json.dumps(now_r.get(k))}")
        for k in sorted(set(self.files) | set(now.files)):
            a, b = self.files.get(k, {}), now.files.get(k, {})
            if a.get("fingerprint") != b.get("fingerprint"):
                out.append(f"{k} ({b.get('path') or a.get('path')}) changed since the records were written")
        for k in sorted(set(self.resolved) | set(now.resolved)):
            if self.resolved.get(k) != now.resolved.get(k):
                out.append(f"{k} was {self.resolved.get(k)}, is {now.resolved.get(k)} now")
        return out


def _checksum(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}\0{a.dtype.str}\0{a.shape}\0".encode())
        h.update(a.tobytes())
    return h.hexdigest()


class ShardStore:
    """The records of one evaluation's shards under ``folder`` (``<out>/shards``)."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)

    def path(self, key: str) -> Path:
        return self.folder / f"{key}.safetensors"

    # ------------------------------------------------------------------ manifest
    def read_manifest(self) -> Manifest | None:
        p = self.folder / MANIFEST
        if not p.is_file():
            return None
        try:
            return Manifest.from_dict(json.loads(p.read_text(encoding="utf-8")))
        except (ValueError, KeyError, TypeError, UnicodeDecodeError) as e:
            raise InputError(p, f"corrupt shard manifest ({type(e).__name__}); delete the folder "
                                "or run with --fresh to start over") from None

    def check(self, now: Manifest) -> None:
        """Refuse records written for another evaluation (one line naming what changed)."""
        then = self.read_manifest()
        if then is None:
            if self.existing():
                raise InputError(self.folder / MANIFEST, "missing beside the shard records, so whose they are is "
                                                         "unknown; run with --fresh to discard them")
            return
        changed = then.changes(now)
        if changed:
            more = f" (and {len(changed) - 3} more)" if len(changed) > 3 else ""
            raise InputError(self.folder / MANIFEST, "the shard records were written for another evaluation: "
                             f"{'; '.join(changed[:3])}{more}; restore it, or run with --fresh to discard them")

    def write_manifest(self, m: Manifest) -> None:
        with atomic_write(self.folder / MANIFEST, "w") as f:
            json.dump(m.to_dict(), f, indent=1, sort_keys=True)
            f.write("\n")

    # ------------------------------------------------------------------ records
    def existing(self) -> set[str]:
        """Keys of the records present (temporary files of a write cut short are not records)."""
        if not self.folder.is_dir():
            return set()
        return {p.stem for p in self.folder.glob("*.safetensors") if not p.name.startswith(".")}

    def write(self, key: str, parts: Parts, digest: str, info: dict | None = None) -> None:
        """Write one shard's ``parts`` (numeric and string arrays) and JSON ``info`` atomically."""
        from safetensors.numpy import save

        arrays, strings, scalars = {}, {}, []
        for part, rec in parts.items():
            for name, a in rec.items():
                a = np.asarray(a)
                if a.dtype.kind in "US":
                    strings[f"{part}/{name}"] = {"shape": list(a.shape), "values": a.reshape(-1).tolist()}
                elif a.dtype.kind in "biuf":
                    arrays[f"{part}/{name}"] = np.ascontiguousarray(a)
                    if a.ndim == 0:  # safetensors reads a 0-d array back as (1,): noted, and restored on reading
                        scalars.append(f"{part}/{name}")
                else:
                    raise TypeError(f"shard {key}: {part}/{name} has dtype {a.dtype}, which a record cannot hold")
        meta = {"format": FORMAT, "version": str(VERSION), "key": key, "manifest": digest,
                "strings": json.dumps(strings), "info": json.dumps(info or {}, allow_nan=False),
                "parts": json.dumps(sorted(parts)), "scalars": json.dumps(scalars), "sha256": _checksum(arrays)}
        data = save(arrays, metadata=meta)
        with atomic_write(self.path(key)) as f:
            f.write(data)

    def read(self, key: str, digest: str) -> tuple[Parts, dict]:
        """One record's parts and info; a damaged file, or one of another key or manifest, is one line naming it."""
        from safetensors import safe_open

        path = self.path(key)
        try:
            with safe_open(str(path), framework="np") as f:
                meta = f.metadata() or {}
                arrays = {name: f.get_tensor(name) for name in f.keys()}
            strings, info, parts = json.loads(meta["strings"]), json.loads(meta["info"]), json.loads(meta["parts"])
            for name in json.loads(meta["scalars"]):
                arrays[name] = arrays[name].reshape(())
        except FileNotFoundError:
            raise InputError(path, "shard record not found (the output folder must be one that every process "
                                   "and node of the run can read)") from None
        except Exception as e:  # safetensors' own error, a header that is not ours, JSON: all mean a damaged file
            raise InputError(path, f"corrupt shard record ({type(e).__name__}: {str(e)[:80]}); delete it and "
                                   "run again to recompute that shard") from None
        if meta.get("format") != FORMAT or meta.get("key") != key:
            raise InputError(path, f"not the shard record of {key} (it says {meta.get('key')!r}); delete it")
        if meta.get("manifest") != digest:
            raise InputError(path, "written for another evaluation than the manifest's; delete it or run with --fresh")
        if _checksum(arrays) != meta.get("sha256"):
            raise InputError(path, "corrupt shard record (its arrays do not match their SHA-256); delete it and "
                                   "run again to recompute that shard")
        out: Parts = {p: {} for p in parts}
        for name, a in arrays.items():
            part, field = name.split("/", 1)
            out[part][field] = a
        for name, s in strings.items():
            part, field = name.split("/", 1)
            out[part][field] = np.array(s["values"], dtype=str).reshape(s["shape"])
        return out, info

    def clear(self) -> None:
        """Remove every record and the manifest (``--fresh``)."""
        shutil.rmtree(self.folder, ignore_errors=True)


def evaluation_manifest(recipe, resolved: dict[str, str]) -> Manifest:
    """The manifest of an evaluation of ``recipe`` (an :class:`~sceneadapt.eval.recipe.EvalRecipe`): its
    resolved sections but ``out``, a fingerprint of each model file it names (absent optional ones as
    ``absent``) and of the evaluation set, and what the sampling ``resolved`` to here."""
    conf = json.loads(json.dumps(recipe.to_dict()))  # tuples as lists, as the file reads back
    conf.pop("out", None)
    files = {key: path for key, path in recipe.required_files()}
    files.update({f"extra row {x.name!r}": x.adapters for x in recipe.scene.extra + recipe.inbetween.extra})
    files["evalset"] = recipe.evalset.path
    return Manifest(conf, {k: {"path": str(p), "fingerprint": fingerprint(p)} for k, p in sorted(files.items())},
                    dict(resolved))
