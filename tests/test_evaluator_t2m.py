"""T2M evaluator: architecture/key layout, masking and ordering against an unpacked per-sample
computation, the word/POS vectoriser, and the pickle-free loader on a synthetic checkpoint."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from sceneadapt.errors import InputError
from sceneadapt.metrics.evaluator import CONVERT_COMMAND, POS_CLASSES, GloveVocabulary, T2MEvaluator

WORDS = ["unk", "sos", "eos", "a", "man", "walk", "forward", "slowly", "the", "chair", "jump"]


@pytest.fixture(scope="module")
def evaluator() -> T2MEvaluator:
    torch.manual_seed(0)
    g = np.random.default_rng(0)
    mean = g.normal(size=263).astype(np.float32)
    std = g.uniform(0.5, 2.0, size=263).astype(np.float32)
    return T2MEvaluator(mean, std, _vocab())


def _vocab() -> GloveVocabulary:
    vectors = np.random.default_rng(1).normal(size=(len(WORDS) + 2, 300)).astype(np.float32)
    return GloveVocabulary.checked(vectors, {w: i + 2 for i, w in enumerate(WORDS)})  # rows 0, 1 unused


def _state(ev: T2MEvaluator) -> dict:
    """The released checkpoint's layout: three state dicts plus entries the loader ignores."""
    return {"movement_encoder": dict(ev.movement_encoder.state_dict()), "text_encoder": dict(ev.text_encoder.state_dict()),
            "motion_encoder": dict(ev.motion_encoder.state_dict()), "epoch": 7,
            "opt_motion_encoder": {"state": {}, "param_groups": [{"lr": 1e-4, "params": [0]}]}}


def _write_release(root: Path, ev: T2MEvaluator, ckpt: dict | None = None) -> Path:
    """A folder in the released layout: t2m/text_mot_match/model/finest.tar, stats, glove/."""
    model_dir = root / "t2m" / "text_mot_match" / "model"
    model_dir.mkdir(parents=True)
    torch.save(_state(ev) if ckpt is None else ckpt, model_dir / "finest.tar")
    np.save(root / "t2m_mean.npy", ev.mean.numpy())
    np.save(root / "t2m_std.npy", ev.std.numpy())
    (root / "glove").mkdir()
    np.save(root / "glove" / "our_vab_data.npy", ev.vocabulary.vectors)
    (root / "glove" / "our_vab_idx.json").write_text(json.dumps(ev.vocabulary.word_to_row))
    return root


def test_released_key_layout_and_sizes(evaluator):
    sd = evaluator.state_dict()
    assert sd["movement_encoder.main.0.weight"].shape == (512, 259, 4)
    assert sd["movement_encoder.main.3.weight"].shape == (512, 512, 4)
    assert sd["motion_encoder.gru.weight_ih_l0"].shape == (3 * 1024, 1024)
    assert sd["motion_encoder.output_net.3.weight"].shape == (512, 1024)
    assert sd["motion_encoder.hidden"].shape == (2, 1, 1024)
    assert sd["text_encoder.pos_emb.weight"].shape == (300, 15)
    assert sd["text_encoder.input_emb.weight"].shape == (512, 300)
    assert sd["text_encoder.gru.weight_hh_l0_reverse"].shape == (3 * 512, 512)
    assert "mean" not in sd and not any(p.requires_grad for p in evaluator.parameters())
    evaluator.train()
    assert not evaluator.training and not evaluator.movement_encoder.main[1].training


def _unpacked_motion_embedding(ev: T2MEvaluator, feats: torch.Tensor, length: int) -> torch.Tensor:
    """One sample, no packing: normalise, zero past the length, GRU over the first length//4 units."""
    x = (feats - ev.mean) / ev.std
    x[length:] = 0.0
    mov = ev.movement_encoder(x[None, :, :-4])[:, : length // 4]
    enc = ev.motion_encoder
    _, last = enc.gru(enc.input_emb(mov), enc.hidden.clone())
    return enc.output_net(torch.cat([last[0], last[1]], -1))[0]


def test_embed_motion_matches_per_sample_unpacked_and_keeps_input_order(evaluator):
    g = torch.Generator().manual_seed(2)
    t = 48
    feats = torch.randn(4, t, 263, generator=g) * evaluator.std + evaluator.mean
    lengths = torch.tensor([21, 48, 4, 33])
    got = evaluator.embed_motion(feats, lengths)
    assert got.shape == (4, 512)
    with torch.no_grad():
        for i in range(4):
            want = _unpacked_motion_embedding(evaluator, feats[i].clone(), int(lengths[i]))
            torch.testing.assert_close(got[i], want, rtol=1e-4, atol=1e-5)
    # frames past the length do not matter at all
    junk = feats.clone()
    junk[0, 21:] = 1e3
    torch.testing.assert_close(evaluator.embed_motion(junk, lengths), got)


def test_tokens_to_vectors_vip_unk_and_padding():
    vocab = _vocab()
    words, pos, length = vocab.vectorize("a/DET man/NOUN walk/VERB forward/ADV slowly/ADV zebra/NOUN chair/PROPN")
    assert words.shape == (22, 300) and pos.shape == (22, 15) and length == 9
    tags = [POS_CLASSES[i] for i in pos.argmax(1)]
    assert tags[:9] == ["OTHER", "DET", "NOUN", "Act_VIP", "Loc_VIP", "Desc_VIP", "OTHER", "Obj_VIP", "OTHER"]
    row = vocab.word_to_row
    np.testing.assert_array_equal(words[0], vocab.vectors[row["sos"]])
    np.testing.assert_array_equal(words[6], vocab.vectors[row["unk"]])  # zebra: unknown → unk, OTHER
    np.testing.assert_array_equal(words[8], vocab.vectors[row["eos"]])
    assert all(t == "OTHER" for t in tags[9:]) and (words[9:] == vocab.vectors[row["unk"]]).all()
    # 25 tokens are cropped to 20, then wrapped: length 22
    _, _, long_len = vocab.vectorize(" ".join(["man/NOUN"] * 25))
    assert long_len == 22
    # an unknown POS tag on a known non-VIP word falls back to OTHER
    _, pos2, _ = vocab.vectorize("the/XYZ")
    assert POS_CLASSES[int(pos2[1].argmax())] == "OTHER"
    with pytest.raises(InputError, match="word/POS"):
        vocab.vectorize("a/DET walk")


def test_embed_text_matches_per_sample_unpacked(evaluator):
    tokens = ["a/DET man/NOUN walk/VERB forward/ADV", "jump/VERB", "the/DET man/NOUN jump/VERB slowly/ADV on/ADP chair/NOUN"]
    got = evaluator.embed_text(tokens)
    enc = evaluator.text_encoder
    with torch.no_grad():
        for i, tok in enumerate(tokens):
            w, p, n = evaluator.vocabulary.vectorize(tok)
            x = enc.input_emb(torch.from_numpy(w[:n]) + enc.pos_emb(torch.from_numpy(p[:n])))
            _, last = enc.gru(x[None], enc.hidden.clone())
            want = enc.output_net(torch.cat([last[0], last[1]], -1))[0]
            torch.testing.assert_close(got[i], want, rtol=1e-4, atol=1e-5)


def test_embed_bad_input(evaluator):
    with pytest.raises(InputError, match=r"\(B, T, 263\)"):
        evaluator.embed_motion(torch.zeros(2, 40, 259), torch.tensor([40, 40]))
    with pytest.raises(InputError, match=r"lengths must lie in \[4, 40\]"):
        evaluator.embed_motion(torch.zeros(2, 40, 263), torch.tensor([3, 40]))
    with pytest.raises(InputError, match="integer tensor"):
        evaluator.embed_motion(torch.zeros(2, 40, 263), torch.tensor([40.0, 40.0]))
    bad = torch.zeros(1, 40, 263)
    bad[0, 5, 5] = float("nan")
    with pytest.raises(InputError, match="NaN"):
        evaluator.embed_motion(bad, torch.tensor([40]))
    with pytest.raises(InputError, match="no GloVe vocabulary"):
        T2MEvaluator().embed_text(["a/DET"])


# ------------------------------------------------------------------------------------------ loader
@pytest.fixture(scope="module")
def release(tmp_path_factory, evaluator) -> Path:
    return _write_release(tmp_path_factory.mktemp("t2m_release"), evaluator)


def test_from_checkpoint_round_trip(release, evaluator):
    loaded = T2MEvaluator.from_checkpoint(release)
    g = torch.Generator().manual_seed(3)
    feats = torch.randn(3, 40, 263, generator=g) * evaluator.std + evaluator.mean
    lengths = torch.tensor([40, 17, 28])
    torch.testing.assert_close(loaded.embed_motion(feats, lengths), evaluator.embed_motion(feats, lengths))
    tokens = ["a/DET man/NOUN walk/VERB", "jump/VERB forward/ADV"]
    torch.testing.assert_close(loaded.embed_text(tokens), evaluator.embed_text(tokens))


def test_checkpoint_missing_keys(tmp_path, evaluator):
    state = _state(evaluator)
    del state["text_encoder"]["gru.bias_hh_l0"]
    root = _write_release(tmp_path / "a", evaluator, state)
    with pytest.raises(InputError, match=r"finest\.tar: text_encoder: missing keys \['gru\.bias_hh_l0'\]"):
        T2MEvaluator.from_checkpoint(root)
    del state["motion_encoder"]
    root = _write_release(tmp_path / "b", evaluator, state)
    with pytest.raises(InputError, match="missing motion_encoder"):
        T2MEvaluator.from_checkpoint(root)


def test_checkpoint_of_another_architecture(tmp_path, evaluator):
    state = _state(evaluator)
    state["movement_encoder"]["main.0.weight"] = torch.zeros(512, 247, 4)  # KIT reads 251 − 4 features
    root = _write_release(tmp_path, evaluator, state)
    with pytest.raises(InputError, match=r"shape mismatch main\.0\.weight \(512, 247, 4\) \(expected \(512, 259, 4\)\)"):
        T2MEvaluator.from_checkpoint(root)


def test_checkpoint_with_pickled_objects_is_refused(tmp_path, evaluator):
    root = _write_release(tmp_path, evaluator, {"movement_encoder": {}, "opt": _Opaque()})
    with pytest.raises(InputError, match=r"holds pickled code \(test_evaluator_t2m\._Opaque\), which is never loaded"):
        T2MEvaluator.from_checkpoint(root)
    (root / "t2m" / "text_mot_match" / "model" / "finest.tar").write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="not a torch evaluator checkpoint file"):
        T2MEvaluator.from_checkpoint(root)


class _Opaque:
    pass


def _small_release(root: Path, ev: T2MEvaluator) -> Path:
    """Stats and GloVe files with a stand-in checkpoint: the faults below are found before it is read."""
    return _write_release(root, ev, {"epoch": 0})


def test_glove_files_of_the_wrong_shape_or_form(tmp_path, evaluator):
    root = _small_release(tmp_path, evaluator)
    np.save(root / "glove" / "our_vab_data.npy", np.zeros((13, 200), np.float32))
    with pytest.raises(InputError, match=r"our_vab_data\.npy: expected shape \(N, 300\), got \(13, 200\)"):
        T2MEvaluator.from_checkpoint(root)
    np.save(root / "glove" / "our_vab_data.npy", np.zeros((5, 300), np.float32))
    with pytest.raises(InputError, match=r"our_vab_idx\.json: .* point outside the 5 vector rows"):
        T2MEvaluator.from_checkpoint(root)
    (root / "glove" / "our_vab_idx.json").unlink()
    (root / "glove" / "our_vab_idx.pkl").write_bytes(b"\x80\x04}\x94.")  # never opened
    with pytest.raises(InputError, match="convert it once") as err:
        T2MEvaluator.from_checkpoint(root)
    assert CONVERT_COMMAND in str(err.value)
    (root / "glove" / "our_vab_idx.json").write_text(json.dumps(["unk", "a"]))
    with pytest.raises(InputError, match="JSON object mapping"):
        T2MEvaluator.from_checkpoint(root)


def test_missing_files_and_bad_stats(tmp_path, evaluator):
    with pytest.raises(InputError, match="no evaluator checkpoint found"):
        T2MEvaluator.from_checkpoint(tmp_path)
    root = _small_release(tmp_path / "r", evaluator)
    np.save(root / "t2m_std.npy", np.zeros(263, np.float32))
    with pytest.raises(InputError, match=r"t2m_std\.npy: 263 entries are not > 0"):
        T2MEvaluator.from_checkpoint(root)
    np.save(root / "t2m_std.npy", np.ones(251, np.float32))
    with pytest.raises(InputError, match=r"t2m_std\.npy: expected shape \(263\)"):
        T2MEvaluator.from_checkpoint(root)
