"""Bad HumanML3D input: one clear line naming the file and the fault, and no cache half-written."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from fixtures_hml import write_hml_dir

from sceneadapt.datamodules.humanml3d import HumanML3DDataModule
from sceneadapt.errors import InputError


@pytest.fixture(scope="module")
def pristine(hml_sample, tmp_path_factory):
    return write_hml_dir(tmp_path_factory.mktemp("hml-src") / "HumanML3D", hml_sample)


@pytest.fixture
def corpus(pristine, tmp_path):
    """A fresh, writable copy of the fixture corpus for each test to damage."""
    root = tmp_path / "HumanML3D"
    shutil.copytree(pristine.root, root)
    return root


def fails(root: Path, cache: Path, split: str = "train", **kw) -> str:
    """Build ``split``; return the InputError line, after checking nothing was left in the cache."""
    args = dict(batch_size=2, abs_root=False, text_encoder="hash:8", cache_dir=str(cache))
    args.update(kw)
    with pytest.raises(InputError) as err:
        dm = HumanML3DDataModule(str(root), **args)
        dm.dataset(split)
    msg = str(err.value)
    assert "\n" not in msg
    left = [p.name for p in cache.rglob("*") if p.is_file()] if cache.exists() else []
    assert not [n for n in left if n.endswith((".npz", ".npy", ".tmp"))], left
    return msg


def first_id(root: Path, split: str) -> str:
    return (root / f"{split}.txt").read_text().split()[0]


def first_train(root: Path) -> str:
    return first_id(root, "train")


def test_truncated_npy(corpus, tmp_path):
    path = corpus / "new_joint_vecs" / f"{first_train(corpus)}.npy"
    path.write_bytes(path.read_bytes()[:-1000])
    msg = fails(corpus, tmp_path / "c")
    assert str(path) in msg and "truncated" in msg


def test_not_an_npy_file(corpus, tmp_path):
    path = corpus / "new_joint_vecs" / f"{first_train(corpus)}.npy"
    path.write_text("this is not numpy")
    msg = fails(corpus, tmp_path / "c")
    assert msg.startswith(str(path)) and "not a valid .npy" in msg


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_nan_or_inf_in_features(corpus, tmp_path, bad):
    path = corpus / "new_joint_vecs" / f"{first_train(corpus)}.npy"
    arr = np.load(path)
    arr[5, 17] = bad
    np.save(path, arr)
    msg = fails(corpus, tmp_path / "c")
    assert msg.startswith(str(path)) and "NaN/inf" in msg


def test_wrong_width(corpus, tmp_path):
    path = corpus / "new_joint_vecs" / f"{first_train(corpus)}.npy"
    np.save(path, np.load(path)[:, :262])
    msg = fails(corpus, tmp_path / "c")
    assert msg.startswith(str(path)) and "(T, 263)" in msg and "262" in msg


def test_malformed_text_line(corpus, tmp_path):
    path = corpus / "texts" / f"{first_train(corpus)}.txt"
    path.write_text(path.read_text() + "a person walks#a/DET person/NOUN\n")
    msg = fails(corpus, tmp_path / "c")
    assert msg.startswith(f"{path}:") and "caption#tokens#start#end" in msg


def test_text_line_with_non_numeric_times(corpus, tmp_path):
    path = corpus / "texts" / f"{first_train(corpus)}.txt"
    path.write_text("a person walks#a/DET#zero#1.0\n")
    msg = fails(corpus, tmp_path / "c")
    assert msg.startswith(f"{path}:1") and "seconds" in msg


def test_split_id_without_motion_file(corpus, tmp_path):
    (corpus / "val.txt").write_text(f"{first_id(corpus, 'val')}\nghost01\n")
    msg = fails(corpus, tmp_path / "c", split="val")
    assert msg.startswith(str(corpus / "new_joint_vecs" / "ghost01.npy")) and "missing" in msg


def test_split_id_without_text_file(corpus, tmp_path):
    name = first_train(corpus)
    (corpus / "texts" / f"{name}.txt").unlink()
    msg = fails(corpus, tmp_path / "c")
    assert msg.startswith(str(corpus / "texts" / f"{name}.txt")) and "not found" in msg


def test_missing_split_file(corpus, tmp_path):
    (corpus / "test.txt").unlink()
    msg = fails(corpus, tmp_path / "c", split="test")
    assert msg.startswith(str(corpus / "test.txt")) and "split file not found" in msg


def test_mean_of_wrong_shape(corpus, tmp_path):
    np.save(corpus / "Mean.npy", np.zeros(262, np.float32))
    msg = fails(corpus, tmp_path / "c")
    assert msg.startswith(str(corpus / "Mean.npy")) and "(263)" in msg


def test_zeros_in_std(corpus, tmp_path):
    std = np.load(corpus / "Std.npy")
    std[100:104] = 0
    np.save(corpus / "Std.npy", std)
    msg = fails(corpus, tmp_path / "c")
    assert msg.startswith(str(corpus / "Std.npy")) and "zero" in msg


@pytest.mark.parametrize("bad_id", ["../escape", "/etc/passwd", ".hidden"])
def test_split_id_escaping_the_root(corpus, tmp_path, bad_id):
    (corpus / "val.txt").write_text(f"{first_id(corpus, 'val')}\n{bad_id}\n")
    msg = fails(corpus, tmp_path / "c", split="val")
    assert "escapes the dataset root" in msg and bad_id.lstrip("/") in msg


def test_motion_dir_escaping_the_root(corpus, tmp_path):
    msg = fails(corpus, tmp_path / "c", motion_dir="../elsewhere")
    assert msg.startswith("../elsewhere") and "escapes the dataset root" in msg


def test_symlink_out_of_the_root(corpus, tmp_path):
    outside = tmp_path / "outside.npy"
    np.save(outside, np.zeros((60, 263), np.float32))
    name = first_train(corpus)
    (corpus / "new_joint_vecs" / f"{name}.npy").unlink()
    (corpus / "new_joint_vecs" / f"{name}.npy").symlink_to(outside)
    msg = fails(corpus, tmp_path / "c")
    assert "escapes the dataset root" in msg


def test_missing_root(tmp_path):
    with pytest.raises(InputError, match="HumanML3D folder not found"):
        HumanML3DDataModule(str(tmp_path / "nowhere"))


def test_short_clips_are_skipped_not_fatal(corpus, tmp_path):
    np.save(corpus / "new_joint_vecs" / "000000.npy", np.zeros((39, 263), np.float32))
    dm = HumanML3DDataModule(str(corpus), abs_root=False, text_encoder="hash:8", cache_dir=str(tmp_path / "c"))
    assert len(dm.index("train")) == 8  # clip 000000 and its two segments are gone
    assert dm.skipped["train"]["too_short"] == 2
