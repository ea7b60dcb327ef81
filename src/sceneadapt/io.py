"""Safe file I/O shared by every module: atomic writes and pickle-free, validated array loads."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import IO

import numpy as np

from sceneadapt.errors import InputError


def _mkstemp(final: Path, prefix: str, suffix: str) -> tuple[int, str]:
    try:
        return tempfile.mkstemp(prefix=prefix, suffix=suffix, dir=final.parent)
    except OSError as e:
        raise InputError(final, f"cannot write here ({e.strerror or e})") from None


def _publish(tmp: str, final: Path) -> None:
    """Rename into place with the permissions a plain ``open()`` would give (mkstemp makes 0600)."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    os.replace(tmp, final)


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb") -> Iterator[IO]:
    """Write to a temporary file beside ``path`` and rename it into place on success.

    On any exception the temporary file is removed and ``path`` is left untouched, so readers
    never see a half-written checkpoint, export or cache.
    """
    path = Path(path)
    parent = path.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(path, f"cannot create the output folder ({e.strerror or e})") from None
    if not os.access(parent, os.W_OK):
        raise InputError(path, "output folder is not writable")
    fd, tmp = _mkstemp(path, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        _publish(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_path(path: str | os.PathLike) -> contextlib.AbstractContextManager[Path]:
    """Like :func:`atomic_write` but yields a temporary *path* for libraries that open files
    themselves (safetensors, imageio, trimesh exporters). The file is renamed into place on success."""

    @contextlib.contextmanager
    def _cm() -> Iterator[Path]:
        final = Path(path)
        try:
            final.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise InputError(final, f"cannot create the output folder ({e.strerror or e})") from None
        if not os.access(final.parent, os.W_OK):
            raise InputError(final, "output folder is not writable")
        fd, tmp = _mkstemp(final, prefix=f".{final.stem}.", suffix=final.suffix)
        os.close(fd)
        try:
            yield Path(tmp)
            # what atomic_write does: the bytes reach the disk before the rename makes them visible
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
            _publish(tmp, final)
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            raise

    return _cm()


def save_npy(path: str | os.PathLike, array: np.ndarray) -> None:
    """``np.save`` through :func:`atomic_write` (no pickle: object arrays are refused)."""
    array = np.asanyarray(array)
    if array.dtype == object:
        raise TypeError(f"{path}: refusing to save an object array (it would need pickle)")
    with atomic_write(path) as f:
        np.save(f, array, allow_pickle=False)


def load_npy(
    path: str | os.PathLike,
    *,
    ndim: int | None = None,
    shape: Sequence[int | None] | None = None,
    finite: bool = False,
    dtype_kind: str | None = None,
    mmap: bool = False,
) -> np.ndarray:
    """Load a ``.npy`` without pickle and check it; every fault raises :class:`InputError`.

    ``shape`` entries of ``None`` match any size; ``dtype_kind`` is a string of accepted numpy
    kinds (``"f"``, ``"fi"``, ``"b"``, ``"U"``...); ``finite`` rejects NaN/inf.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file not found")
    with open(path, "rb") as f:
        magic = f.read(6)
    if magic != b"\x93NUMPY":
        raise InputError(path, "not a .npy file (no NumPy header)" if magic else "empty file, not a .npy")
    try:
        arr = np.load(path, allow_pickle=False, mmap_mode="r" if mmap else None)
    except ValueError as e:
        msg = str(e)
        if "pickle" in msg:
            raise InputError(path, "holds pickled objects, which are refused") from None
        raise InputError(path, f"not a valid .npy file ({msg})") from None
    except (OSError, EOFError) as e:
        raise InputError(path, f"not a valid .npy file (truncated or unreadable: {e})") from None
    if not isinstance(arr, np.ndarray):
        raise InputError(path, "expected a single array (.npy), got an archive")
    if dtype_kind is not None and arr.dtype.kind not in dtype_kind:
        raise InputError(path, f"unexpected dtype {arr.dtype}")
    want = shape
    if want is not None:
        ok = arr.ndim == len(want) and all(w is None or w == s for w, s in zip(want, arr.shape))
        if not ok:
            pretty = "(" + ", ".join("N" if w is None else str(w) for w in want) + ")"
            raise InputError(path, f"expected shape {pretty}, got {tuple(arr.shape)}")
    elif ndim is not None and arr.ndim != ndim:
        raise InputError(path, f"expected a {ndim}-d array, got shape {tuple(arr.shape)}")
    if finite and arr.dtype.kind == "f" and not np.isfinite(arr).all():
        bad = int((~np.isfinite(arr)).sum())
        raise InputError(path, f"contains {bad} NaN/inf values")
    return arr


def inside_root(root: str | os.PathLike, rel: str | os.PathLike) -> Path:
    """Join ``rel`` onto ``root`` and refuse paths that escape it (``../``, absolute, links out)."""
    root_r = Path(root).resolve()
    p = (root_r / rel).resolve()
    if p != root_r and root_r not in p.parents:
        raise InputError(rel, f"path escapes the dataset root {root_r}")
    return p


# ---------------------------------------------------------------------------------------------
# output sets: whole or absent


def _blocking_parent(path: Path) -> Path | None:
    """The first existing ancestor of ``path`` that is not a folder (``out`` under a file), if any."""
    for parent in [path, *path.parents]:
        if parent.exists():
            return None if parent.is_dir() else parent
    return None


def _check_targets(stage: Path, out: Path) -> list[tuple[Path, Path]]:
    """(staged file, final path) pairs, refusing any final path that is a folder or lies under a file."""
    moves = []
    for src in sorted(p for p in stage.rglob("*") if not p.is_dir()):
        dst = out / src.relative_to(stage)
        if dst.is_dir():
            raise InputError(dst, "is a folder, so the output file cannot take its place (nothing was written)")
        blocker = _blocking_parent(dst.parent)
        if blocker is not None:
            raise InputError(blocker, f"is a file, so {dst} cannot be written under it (nothing was written)")
        moves.append((src, dst))
    return moves


def check_output_dir(out: str | os.PathLike, names: Sequence[str] = ()) -> None:
    """Fail early, creating nothing, when the output folder ``out`` cannot receive ``names``
    (relative paths): ``out`` is a file or lies under one, a name is taken by a folder, or the
    place is not writable (read-only filesystem, ``/proc``)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(out, "exists and is not a folder (the output must be a folder)")
    blocker = _blocking_parent(out)
    if blocker is not None:
        raise InputError(out, f"cannot be created: {blocker} is a file, not a folder")
    for name in names:
        dst = out / name
        if dst.is_dir():
            raise InputError(dst, "is a folder, so the output file cannot take its place")
        sub_blocker = _blocking_parent(dst.parent)
        if sub_blocker is not None:
            raise InputError(sub_blocker, f"is a file, so {dst} cannot be written under it")
    existing = next(p for p in [out, *out.parents] if p.exists())
    try:  # a real probe: access() says yes to root on /proc and on some read-only mounts
        os.rmdir(tempfile.mkdtemp(prefix=".probe.", dir=existing))
    except OSError as e:
        raise InputError(out, f"cannot write here ({e.strerror or type(e).__name__})") from None


@contextlib.contextmanager
def staged_output(out: str | os.PathLike, names: Sequence[str] = ()) -> Iterator[Path]:
    """Write an output *set* (several files) so that it appears whole or not at all.

    Yields a temporary folder beside ``out``; the caller writes every file there under its final
    relative name. On success the files move into ``out`` (the folder itself is renamed into place
    when ``out`` does not exist yet); on any exception the temporary folder and any parent folders
    created for it are removed, so a failure leaves nothing new. ``names`` (relative paths) are
    checked before the caller starts, so an obstacle (a folder where a file goes) fails early.
    """
    out = Path(out)
    check_output_dir(out, names)
    created = [p for p in [out.parent, *out.parent.parents] if not p.exists()]
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    except OSError as e:
        _remove_empty(created)
        raise InputError(out, f"cannot write here ({e.strerror or type(e).__name__})") from None
    try:
        yield stage
        if not out.exists():
            os.chmod(stage, 0o777 & ~_umask())
            os.replace(stage, out)
        else:
            for src, dst in _check_targets(stage, out):
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(src, dst)
    except BaseException as e:
        _rmtree(stage)
        _remove_empty(created)
        if isinstance(e, OSError) and not isinstance(e, InputError):
            raise InputError(out, f"cannot write the output ({e.strerror or type(e).__name__}; nothing was written)") from None
        raise
    _rmtree(stage)


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


def _rmtree(path: Path) -> None:
    import shutil

    shutil.rmtree(path, ignore_errors=True)


def _remove_empty(folders: list[Path]) -> None:
    for folder in folders:  # deepest first, as listed
        with contextlib.suppress(OSError):
            folder.rmdir()


# ---------------------------------------------------------------------------------------------
# torch files without pickle


def _pickled_global(data: bytes) -> str | None:
    """The first class/function a pickle stream would import (``module.name``), read without running it."""
    import pickletools

    strings: list[str] = []
    try:
        for op, arg, _ in pickletools.genops(data):
            if op.name in ("GLOBAL", "INST"):
                return str(arg).replace(" ", ".")
            if op.name == "STACK_GLOBAL":
                return ".".join(strings[-2:]) if len(strings) >= 2 else "an object"
            if op.name in ("REDUCE", "BUILD", "OBJ", "NEWOBJ", "NEWOBJ_EX"):
                return "an object"
            if isinstance(arg, str):
                strings.append(arg)
    except Exception:  # noqa: BLE001 -- not a pickle stream at all (genops raises many types)
        return None
    return None


def _pickle_streams(path: Path) -> list[bytes]:
    """The pickle bytes of a torch file: ``*/data.pkl`` of a zip checkpoint, else the file itself."""
    import zipfile

    try:
        if zipfile.is_zipfile(path):
            with zipfile.ZipFile(path) as z:
                return [z.read(n) for n in z.namelist() if n.endswith(".pkl")]
        return [path.read_bytes()]
    except (OSError, zipfile.BadZipFile, ValueError, EOFError):
        return []


def load_torch_file(path: str | os.PathLike, what: str = "checkpoint", *, mmap: bool = False):
    """``torch.load(weights_only=True)`` with every fault one :class:`InputError` line naming ``path``.

    A file whose pickle would import code (a class, a function) is refused as such and never
    loaded; torch's own advice to retry without ``weights_only`` is not passed on.
    """
    import re
    import warnings

    import torch

    path = Path(path)
    if path.is_dir():
        raise InputError(path, f"is a folder, not a {what} file")
    if not path.is_file():
        raise InputError(path, f"{what} not found")
    if path.stat().st_size == 0:
        raise InputError(path, f"empty file, not a {what}")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch warns about pickle protocols before failing
            return torch.load(path, map_location="cpu", weights_only=True, mmap=mmap)
    except Exception as e:  # noqa: BLE001 -- torch raises several types for foreign, torn and hostile files
        text = str(e)
        found = re.search(r"GLOBAL (\S+?)(?: whose|\s|$)", text)
        name = found.group(1) if found else next(filter(None, map(_pickled_global, _pickle_streams(path))), None)
        if name is not None:
            raise InputError(path, f"holds pickled code ({name}), which is never loaded") from None
        if "central directory" in text or isinstance(e, EOFError):
            raise InputError(path, f"truncated or damaged {what} (the file ends early)") from None
        if mmap and "mmap" in text:
            return load_torch_file(path, what)
        import zipfile

        kind = "a zip archive without torch's records" if zipfile.is_zipfile(path) else "unrecognised format"
        raise InputError(path, f"not a torch {what} file ({kind})") from None

def file_sha256(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes, read in 1 MiB chunks."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def cache_dir_for(kind: str, root: str | os.PathLike) -> Path:
    """The one cache policy for datasets: ``$SCENEADAPT_CACHE`` (default ``~/.cache/sceneadapt``) /
    ``<kind>-<hash of the resolved dataset root>``; never inside the dataset (which may be read-only)
    unless a ``cache_dir`` is passed explicitly."""
    import hashlib

    base = Path(os.environ.get("SCENEADAPT_CACHE") or "~/.cache/sceneadapt").expanduser()
    return base / f"{kind}-{hashlib.blake2b(str(Path(root).resolve()).encode(), digest_size=6).hexdigest()}"
