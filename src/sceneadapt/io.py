"""Safe file I/O shared by every module: atomic writes and pickle-free, validated array loads."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import IO, Iterator, Sequence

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
