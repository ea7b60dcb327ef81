"""The HumanML3D release read once into a cached, pickle-free index (docs/facts.md §1.5).

For one split file (``train.txt`` ...) the index lists every *sample* the reference loader would
make: a whole clip with its whole-clip captions (``start == end == 0``), plus one sample per
sub-segment line (``motion[int(start*20):int(end*20)]`` with that caption only). Clips outside
``40 <= T < 200`` are skipped with all their segments, as are segments outside the same range;
skips are counted, not fatal. Every bad file is fatal, with one line naming it.

On disk, in ``cache_dir`` (a split's files share ``<split>-<key>``; ``key`` hashes the split file,
every listed file's size and mtime, and the filter settings, so edits rebuild it):
    <split>-<key>.features.npy   (F, 263) float32, the kept clips back to back (memory-mapped)
    <split>-<key>.index.npz      names, offsets, segment bounds, captions and tokens (str arrays)
Both are written atomically, the index last, so a present index means a complete pair.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sceneadapt.errors import InputError
from sceneadapt.io import atomic_path, atomic_write, inside_root
from sceneadapt.motion import FEATURE_DIM, FPS

log = logging.getLogger(__name__)

INDEX_VERSION = 1


@dataclass(frozen=True)
class IndexConfig:
    """Filters of the reference t2m loader (docs/facts.md §1.5)."""

    motion_dir: str = "new_joint_vecs"
    text_dir: str = "texts"
    min_length: int = 40  # keep 40 <= len < 200
    max_length: int = 200
    fps: int = FPS


@dataclass
class HmlIndex:
    """Samples of one split. Sample ``i`` is frames ``[start[i], end[i])`` of clip ``clip[i]``,
    i.e. rows ``clip_offsets[clip[i]] + start[i] ...`` of ``features``; its captions are
    ``captions[caption_offsets[i]:caption_offsets[i + 1]]`` (same for ``tokens``)."""

    key: str
    features: np.ndarray  # (F, 263) float32, memory-mapped from features_path
    features_path: Path
    clip_names: np.ndarray  # (C,) str
    clip_offsets: np.ndarray  # (C,) int64
    clip_lengths: np.ndarray  # (C,) int64
    names: np.ndarray  # (S,) str: the clip id, or "<id>@<line>" for a sub-segment
    clip: np.ndarray  # (S,) int64
    start: np.ndarray  # (S,) int64
    end: np.ndarray  # (S,) int64
    caption_offsets: np.ndarray  # (S + 1,) int64
    captions: np.ndarray  # (K,) str
    tokens: np.ndarray  # (K,) str
    skipped: dict[str, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.names)

    def __getstate__(self) -> dict:
        # Pickling a memmap copies its data: send the path to spawned workers instead.
        return {**self.__dict__, "features": None}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.features = np.load(self.features_path, mmap_mode="r", allow_pickle=False).view(np.ndarray)

    def clip_features(self, c: int) -> np.ndarray:
        """``(T, 263)`` float32 view of kept clip ``c``."""
        o = int(self.clip_offsets[c])
        return self.features[o : o + int(self.clip_lengths[c])]


def read_split(root: Path, split: str) -> list[str]:
    """Clip ids of ``<root>/<split>.txt`` (one per line, blank lines ignored)."""
    path = inside_root(root, f"{split}.txt")
    if not path.is_file():
        raise InputError(path, "split file not found")
    try:
        ids = [line.strip() for line in path.read_text(encoding="utf-8").splitlines()]
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(path, f"cannot read the split file ({e})") from None
    return list(dict.fromkeys(i for i in ids if i))  # a repeated id is one clip, as in the reference dict


def parse_text_file(path: Path) -> list[tuple[str, str, float, float]]:
    """``caption#tokens#start#end`` lines -> ``(caption, tokens, start_s, end_s)``; NaN tags -> 0."""
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise InputError(path, "text file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(path, f"cannot read the text file ({e})") from None
    out = []
    for lineno, line in enumerate(lines, 1):
        if not line.strip():
            continue
        parts = line.strip().split("#")
        if len(parts) != 4:
            raise InputError(f"{path}:{lineno}", f"expected 'caption#tokens#start#end', got {len(parts)} '#'-fields")
        try:
            start, end = (0.0 if math.isnan(v) else v for v in (float(parts[2]), float(parts[3])))
        except ValueError:
            raise InputError(f"{path}:{lineno}", f"start/end must be seconds, got {parts[2]!r}, {parts[3]!r}") from None
        if start < 0 or end < 0 or math.isinf(start) or math.isinf(end):
            raise InputError(f"{path}:{lineno}", f"start/end must be finite and >= 0, got {start}, {end}")
        out.append((parts[0].strip(), parts[1].strip(), start, end))
    return out


@dataclass(frozen=True)
class _NpyLayout:
    rows: int
    dtype: np.dtype
    offset: int  # byte offset of the data
    fortran: bool


def _npy_layout(path: str) -> _NpyLayout:
    """Check a ``(T, 263)`` float .npy from its header alone; truncation and bad headers raise."""
    try:
        with open(path, "rb") as f:
            version = np.lib.format.read_magic(f)
            reader = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            shape, fortran, dtype = reader(f)
            offset, size = f.tell(), os.fstat(f.fileno()).st_size
    except FileNotFoundError:
        raise InputError(path, "listed in the split file but the motion file is missing") from None
    except (ValueError, OSError, EOFError) as e:
        raise InputError(path, f"not a valid .npy file ({e})") from None
    if dtype.kind != "f" or len(shape) != 2 or shape[1] != FEATURE_DIM:
        raise InputError(path, f"expected float features of shape (T, {FEATURE_DIM}), got {dtype} {tuple(shape)}")
    if size < offset + shape[0] * shape[1] * dtype.itemsize:
        raise InputError(path, f"truncated .npy file ({size} bytes, header says {tuple(shape)} {dtype})")
    return _NpyLayout(int(shape[0]), dtype, offset, bool(fortran))


def _read_features(path: str, lay: _NpyLayout) -> np.ndarray:
    """The ``(T, 263)`` data of a file already checked by :func:`_npy_layout`, finite or InputError."""
    with open(path, "rb") as f:
        f.seek(lay.offset)
        flat = np.fromfile(f, dtype=lay.dtype, count=lay.rows * FEATURE_DIM)
    if flat.size != lay.rows * FEATURE_DIM:
        raise InputError(path, "truncated .npy file (changed while indexing?)")
    arr = flat.reshape((lay.rows, FEATURE_DIM), order="F" if lay.fortran else "C")
    if not np.isfinite(arr).all():
        raise InputError(path, f"contains {int((~np.isfinite(arr)).sum())} NaN/inf values")
    return arr


def index_key(root: Path, split: str, ids: list[str], cfg: IndexConfig) -> str:
    """Hash of everything the index depends on (cheap: one ``stat`` per file)."""
    h = hashlib.blake2b(digest_size=16)
    h.update(json.dumps([INDEX_VERSION, str(root), split, cfg.__dict__]).encode())
    for name in ids:
        h.update(name.encode() + b"\0")
        for sub, ext in ((cfg.motion_dir, ".npy"), (cfg.text_dir, ".txt")):
            try:
                st = os.stat(os.path.join(root, sub, name + ext))
                h.update(f"{st.st_size}:{st.st_mtime_ns};".encode())
            except OSError:
                h.update(b"missing;")
    return h.hexdigest()


def _clip_file(root: Path, folder: str, name: str, ext: str) -> str:
    """``<folder>/<name><ext>`` for a plain clip id; a symlink is followed only if it stays inside
    ``root`` (resolving every file would dominate the cold index time)."""
    if not name or name.startswith(".") or "/" in name or "\\" in name:
        raise InputError(f"{folder}/{name}{ext}", "clip id is not a plain file name (path escapes the dataset root?)")
    path = os.path.join(folder, name + ext)
    if os.path.islink(path):
        inside_root(root, path)
    return path


def build_index(root: Path, split: str, ids: list[str], cfg: IndexConfig, key: str, cache_dir: Path) -> HmlIndex:
    """Read, validate and pack one split (see module docstring); returns the loaded index."""
    motion_dir, text_dir = inside_root(root, cfg.motion_dir), inside_root(root, cfg.text_dir)
    for d in (motion_dir, text_dir):
        if not d.is_dir():
            raise InputError(d, "folder not found (not a HumanML3D release directory?)")
    skipped: Counter[str] = Counter()
    kept: list[tuple[str, str, _NpyLayout]] = []
    samples: list[tuple[int, int, int, str, list[tuple[str, str]]]] = []
    ok = lambda n: cfg.min_length <= n < cfg.max_length  # noqa: E731
    for name in ids:
        mpath = _clip_file(root, str(motion_dir), name, ".npy")
        layout = _npy_layout(mpath)
        length = layout.rows
        lines = parse_text_file(Path(_clip_file(root, str(text_dir), name, ".txt")))
        if not ok(length):
            skipped["too_short" if length < cfg.min_length else "too_long"] += 1
            continue
        whole = [(c, t) for c, t, s, e in lines if s == 0.0 and e == 0.0]
        clip_samples = [(0, length, name, whole)] if whole else []
        for lineno, (c, t, s, e) in enumerate(lines, 1):
            if s == 0.0 and e == 0.0:
                continue
            a, b = int(s * cfg.fps), min(int(e * cfg.fps), length)
            if ok(b - a):
                clip_samples.append((a, b, f"{name}@{lineno}", [(c, t)]))
            else:
                skipped["segment_out_of_range"] += 1
        if not clip_samples:
            skipped["no_usable_caption"] += 1
            continue
        samples += [(len(kept), a, b, n, caps) for a, b, n, caps in clip_samples]
        kept.append((name, mpath, layout))

    if not samples:
        raise InputError(root / f"{split}.txt", f"no usable clips (skipped: {dict(skipped) or 'none listed'})")
    lengths = np.array([lay.rows for _, _, lay in kept], np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    stem = cache_dir / f"{split}-{key[:20]}"
    feat_path = Path(f"{stem}.features.npy")
    with atomic_path(feat_path) as tmp:
        packed = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.float32, shape=(int(lengths.sum()), FEATURE_DIM))
        for (_, mpath, layout), o in zip(kept, offsets):
            packed[o : o + layout.rows] = _read_features(mpath, layout)
        packed.flush()
        del packed
    caps = [c for *_, cs in samples for c in cs]
    arrays = dict(
        key=np.array(key),
        clip_names=np.array([n for n, _, _ in kept]),
        clip_offsets=offsets,
        clip_lengths=lengths,
        names=np.array([s[3] for s in samples]),
        clip=np.array([s[0] for s in samples], np.int64),
        start=np.array([s[1] for s in samples], np.int64),
        end=np.array([s[2] for s in samples], np.int64),
        caption_offsets=np.concatenate([[0], np.cumsum([len(s[4]) for s in samples])]).astype(np.int64),
        captions=np.array([c for c, _ in caps]),
        tokens=np.array([t for _, t in caps]),
        skipped_keys=np.array(sorted(skipped) or [""]),
        skipped_counts=np.array([skipped[k] for k in sorted(skipped)] or [0], np.int64),
    )
    with atomic_write(f"{stem}.index.npz") as f:
        np.savez(f, **arrays)
    for old in cache_dir.glob(f"{split}-*.index.npz"):  # an older build of this split
        if old.name != f"{stem.name}.index.npz":
            old.unlink(missing_ok=True)
            Path(str(old).replace(".index.npz", ".features.npy")).unlink(missing_ok=True)
    # Once per build, visibly: skips are expected (HumanML3D has clips under 2 s) but worth knowing.
    (log.warning if skipped else log.info)(
        "%s: indexed %d samples from %d clips; skipped %s", split, len(samples), len(kept), dict(skipped) or "none"
    )
    index = load_index(stem, key)
    if index is None:
        raise InputError(cache_dir, "the index just written cannot be read back (cache folder changed underneath?)")
    return index


def load_index(stem: Path, key: str) -> HmlIndex | None:
    """The cached index at ``stem`` if it exists and matches ``key``, else None."""
    ipath, fpath = Path(f"{stem}.index.npz"), Path(f"{stem}.features.npy")
    if not ipath.is_file() or not fpath.is_file():
        return None
    try:
        with np.load(ipath, allow_pickle=False) as z:
            a = {k: z[k] for k in z.files}
        # a plain ndarray view of the map: slicing an np.memmap costs a Python hook per slice
        features = np.load(fpath, mmap_mode="r", allow_pickle=False).view(np.ndarray)
    except (OSError, ValueError, EOFError) as e:
        log.warning("%s: unreadable index cache (%s); rebuilding", ipath, e)
        return None
    if str(a.get("key")) != key or features.ndim != 2 or features.shape[1] != FEATURE_DIM:
        return None
    skipped = {str(k): int(v) for k, v in zip(a["skipped_keys"], a["skipped_counts"]) if str(k)}
    fields = ("clip_names", "clip_offsets", "clip_lengths", "names", "clip", "start", "end",
              "caption_offsets", "captions", "tokens")  # fmt: skip
    return HmlIndex(key=key, features=features, features_path=fpath, skipped=skipped, **{k: a[k] for k in fields})


def open_index(root: Path, split: str, cfg: IndexConfig, cache_dir: Path) -> HmlIndex:
    """Load ``split``'s index from ``cache_dir``, building it first if absent or stale."""
    ids = read_split(root, split)
    key = index_key(root, split, ids, cfg)
    index = load_index(cache_dir / f"{split}-{key[:20]}", key)
    return index if index is not None else build_index(root, split, ids, cfg, key, cache_dir)
