"""sceneadapt.io: atomic writes and validated, pickle-free .npy loads."""

import numpy as np
import pytest

from sceneadapt.errors import InputError
from sceneadapt.io import atomic_write, inside_root, load_npy, save_npy


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.bin"
    with pytest.raises(RuntimeError):
        with atomic_write(target) as f:
            f.write(b"half")
            raise RuntimeError("boom")
    assert not target.exists() and list(tmp_path.iterdir()) == []


def test_save_and_load_roundtrip(tmp_path):
    a = np.arange(12, dtype=np.float32).reshape(3, 4)
    save_npy(tmp_path / "a.npy", a)
    np.testing.assert_array_equal(load_npy(tmp_path / "a.npy", shape=(None, 4)), a)


@pytest.mark.parametrize("content, fault", [(b"", "empty file"), (b"hello world", "not a .npy file")])
def test_not_npy(tmp_path, content, fault):
    p = tmp_path / "bad.npy"
    p.write_bytes(content)
    with pytest.raises(InputError, match=fault) as e:
        load_npy(p)
    assert str(p) in str(e.value)


def test_truncated_and_pickled(tmp_path):
    p = tmp_path / "t.npy"
    np.save(p, np.zeros((100, 263), np.float32))
    p.write_bytes(p.read_bytes()[:300])
    with pytest.raises(InputError, match="truncated|not a valid"):
        load_npy(p)
    q = tmp_path / "obj.npy"
    np.save(q, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(InputError, match="pickled"):
        load_npy(q)


def test_shape_and_finite_checks(tmp_path):
    p = tmp_path / "x.npy"
    np.save(p, np.array([[1.0, np.nan]], np.float32))
    with pytest.raises(InputError, match=r"expected shape \(N, 263\)"):
        load_npy(p, shape=(None, 263))
    with pytest.raises(InputError, match="NaN"):
        load_npy(p, finite=True)


def test_inside_root(tmp_path):
    assert inside_root(tmp_path, "a/b.npy") == (tmp_path / "a/b.npy").resolve()
    with pytest.raises(InputError, match="escapes"):
        inside_root(tmp_path, "../../etc/passwd")


def test_written_files_get_normal_permissions_and_bad_folders_one_line(tmp_path):
    import os

    save_npy(tmp_path / "p.npy", np.zeros(3, np.float32))
    umask = os.umask(0)
    os.umask(umask)
    assert (tmp_path / "p.npy").stat().st_mode & 0o777 == 0o666 & ~umask
    with pytest.raises(InputError, match="cannot"):
        save_npy("/proc/sceneadapt-test/x.npy", np.zeros(3, np.float32))
