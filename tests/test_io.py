"""sceneadapt.io: atomic writes and validated, pickle-free .npy loads."""

from pathlib import Path

import numpy as np
import pytest

from sceneadapt.errors import InputError
from sceneadapt.io import atomic_write, inside_root, load_npy, save_npy


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.bin"
    with pytest.raises(RuntimeError), atomic_write(target) as f:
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


def test_staged_output_is_whole_or_absent(tmp_path):
    from sceneadapt.io import staged_output

    out = tmp_path / "deep" / "out"
    with pytest.raises(RuntimeError), staged_output(out) as stage:
        save_npy(stage / "a.npy", np.zeros(3))
        raise RuntimeError("the second file failed")
    assert list(tmp_path.iterdir()) == []  # neither the file, the stage nor the parents it made
    with staged_output(out) as stage:
        save_npy(stage / "a.npy", np.zeros(3))
        save_npy(stage / "sub" / "b.npy", np.ones(3))
    assert sorted(p.name for p in out.rglob("*.npy")) == ["a.npy", "b.npy"]
    assert sorted(p.name for p in out.parent.iterdir()) == ["out"]  # no stage left beside it
    # into an existing folder: a name taken by a folder (found only at the end) moves nothing
    (out / "c.npy").mkdir()
    with pytest.raises(InputError, match="c.npy"), staged_output(out) as stage:
        save_npy(stage / "a.npy", np.full(3, 7.0))
        save_npy(stage / "c.npy", np.zeros(3))
    assert np.load(out / "a.npy").tolist() == [0.0, 0.0, 0.0]  # the old a.npy, untouched
    assert sorted(p.name for p in out.parent.iterdir()) == ["out"]


def test_check_output_dir_refuses_files_and_unwritable_places(tmp_path):
    from sceneadapt.io import check_output_dir

    (tmp_path / "f").write_text("x")
    for out, fault in ((tmp_path / "f", "not a folder"), (tmp_path / "f" / "sub", "is a file"),
                       (Path("/proc/sceneadapt-x"), "cannot write")):
        with pytest.raises(InputError, match=fault):
            check_output_dir(out)
    with pytest.raises(InputError, match="is a file"):
        check_output_dir(tmp_path, ["f/inner.npy"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f"]


def test_atomic_path_fsyncs_before_the_rename(tmp_path, monkeypatch):
    import os

    from sceneadapt.io import atomic_path

    events = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(os, "fsync", lambda fd: (events.append("fsync"), real_fsync(fd))[1])
    monkeypatch.setattr(os, "replace", lambda a, b: (events.append("replace"), real_replace(a, b))[1])
    with atomic_path(tmp_path / "x.bin") as tmp:
        tmp.write_bytes(b"data")
    assert events == ["fsync", "replace"] and (tmp_path / "x.bin").read_bytes() == b"data"


def test_torch_files_load_without_pickle(tmp_path):
    import pickle

    import torch

    from sceneadapt.io import load_torch_file

    class Hostile:
        def __reduce__(self):
            return (print, ("ran",))

    torch.save({"w": torch.ones(2), "x": Hostile()}, tmp_path / "zip.pt")
    (tmp_path / "raw.pt").write_bytes(pickle.dumps(Hostile()))
    for name in ("zip.pt", "raw.pt"):
        with pytest.raises(InputError, match=r"holds pickled code \((builtins\.)?print\), which is never loaded") as e:
            load_torch_file(tmp_path / name)
        assert "weights_only" not in str(e.value)
    torch.save({"w": torch.ones(2)}, tmp_path / "ok.pt")
    assert load_torch_file(tmp_path / "ok.pt")["w"].tolist() == [1.0, 1.0]
