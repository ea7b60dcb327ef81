"""The T2M evaluator's word vectors: the released GloVe subset and the word/POS token field.

Facts (docs/facts.md §1.5, §5.1): HumanML3D captions carry a token field of space-separated
``word/POS`` items (spaCy tags). The evaluator text encoder reads, per token, a 300-d GloVe vector
plus a one-hot over 15 POS classes; words in the five "VIP" lists override their tag with the
list's class (only for words in the vocabulary), and words outside the vocabulary become ``unk``
with class OTHER. A caption is wrapped ``sos/OTHER … eos/OTHER`` and padded with ``unk/OTHER`` to
22 tokens; captions with 20 or more tokens are cropped to 20 before wrapping.

Files (the release's ``glove/`` folder): ``our_vab_data.npy`` (V, 300) float32 and the word→row
mapping. The release ships that mapping as a pickle (``our_vab_idx.pkl``), and sceneadapt never
unpickles anything, so convert it once yourself, in the glove folder, with::

    python -c "import json,pickle; json.dump(pickle.load(open('our_vab_idx.pkl','rb')), open('our_vab_idx.json','w'))"

(``our_vab_words.pkl`` is not needed: the words are the mapping's keys.)
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from sceneadapt.errors import InputError
from sceneadapt.io import load_npy

__all__ = ["POS_CLASSES", "VIP_WORDS", "GloveVocabulary", "CONVERT_COMMAND", "MAX_TEXT_LEN"]

POS_CLASSES = ("VERB", "NOUN", "DET", "ADP", "NUM", "AUX", "PRON", "ADJ", "ADV",
               "Loc_VIP", "Body_VIP", "Obj_VIP", "Act_VIP", "Desc_VIP", "OTHER")
_POS_INDEX = {p: i for i, p in enumerate(POS_CLASSES)}

# VIP word lists; the first list that holds a word gives its class (docs/facts.md §5.1)
VIP_WORDS: dict[str, frozenset[str]] = {
    "Loc_VIP": frozenset("left right clockwise counterclockwise anticlockwise forward back backward "
                         "up down straight curve".split()),
    "Body_VIP": frozenset("arm chin foot feet face hand mouth leg waist eye knee shoulder thigh".split()),
    "Obj_VIP": frozenset("stair dumbbell chair window floor car ball handrail baseball basketball".split()),
    "Act_VIP": frozenset("walk run swing pick bring kick put squat throw hop dance jump turn stumble stop "
                         "sit lift lower raise wash stand kneel stroll rub bend balance flap jog shuffle "
                         "lean rotate spin spread climb".split()),
    "Desc_VIP": frozenset("slowly carefully fast careful slow quickly happy angry sad happily angrily "
                          "sadly".split()),
}

MAX_TEXT_LEN = 20  # tokens kept before wrapping with sos/eos; padded length is MAX_TEXT_LEN + 2
WORD_DIM = 300
CONVERT_COMMAND = ("python -c \"import json,pickle; json.dump(pickle.load(open('our_vab_idx.pkl','rb')), "
                   "open('our_vab_idx.json','w'))\"")


@dataclass(frozen=True)
class GloveVocabulary:
    """Word vectors ``vectors (V, 300)`` and ``word_to_row`` (must contain ``unk``)."""

    vectors: np.ndarray
    word_to_row: dict[str, int]

    @classmethod
    def from_dir(cls, glove_dir: str | os.PathLike) -> "GloveVocabulary":
        """Load ``our_vab_data.npy`` and ``our_vab_idx.json`` from ``glove_dir`` (pickle-free)."""
        glove_dir = Path(glove_dir)
        vectors = load_npy(glove_dir / "our_vab_data.npy", shape=(None, WORD_DIM), finite=True, dtype_kind="f")
        idx_path = glove_dir / "our_vab_idx.json"
        if not idx_path.is_file():
            hint = (f"; the released our_vab_idx.pkl is a pickle, which is never loaded: convert it once in "
                    f"{glove_dir} with: {CONVERT_COMMAND}") if (glove_dir / "our_vab_idx.pkl").is_file() else ""
            raise InputError(idx_path, f"file not found (the word→row mapping of the GloVe vectors){hint}")
        try:
            mapping = json.loads(idx_path.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise InputError(idx_path, f"not valid JSON ({e})") from None
        if not isinstance(mapping, dict) or not all(
                isinstance(k, str) and isinstance(v, int) and not isinstance(v, bool) for k, v in mapping.items()):
            raise InputError(idx_path, "expected a JSON object mapping each word to an integer row")
        return cls.checked(np.asarray(vectors, dtype=np.float32), mapping, where=idx_path)

    @classmethod
    def checked(cls, vectors: np.ndarray, word_to_row: dict[str, int],
                where: str | os.PathLike = "GloveVocabulary") -> "GloveVocabulary":
        """Validate rows against ``vectors`` and require ``unk``."""
        if vectors.ndim != 2 or vectors.shape[1] != WORD_DIM:
            raise InputError(where, f"word vectors must have shape (V, {WORD_DIM}), got {tuple(vectors.shape)}")
        bad = [w for w, r in word_to_row.items() if not 0 <= r < len(vectors)]
        if bad:
            raise InputError(where, f"{len(bad)} word(s) point outside the {len(vectors)} vector rows, e.g. {bad[0]!r}")
        if "unk" not in word_to_row:
            raise InputError(where, "the vocabulary has no 'unk' entry (needed for unknown words)")
        return cls(vectors, dict(word_to_row))

    # ----------------------------------------------------------------------------- token field
    def vectorize(self, token_field: str, where: str = "tokens") -> tuple[np.ndarray, np.ndarray, int]:
        """One caption's ``word/POS`` field → (word vectors (22, 300), POS one-hots (22, 15), length)."""
        items = token_field.split()
        for item in items:
            if "/" not in item:
                raise InputError(where, f"token {item!r} is not of the form word/POS")
        items = items[:MAX_TEXT_LEN]
        wrapped = ["sos/OTHER", *items, "eos/OTHER"]
        length = len(wrapped)
        wrapped += ["unk/OTHER"] * (MAX_TEXT_LEN + 2 - length)
        words = np.empty((len(wrapped), WORD_DIM), dtype=np.float32)
        pos = np.zeros((len(wrapped), len(POS_CLASSES)), dtype=np.float32)
        for i, item in enumerate(wrapped):
            word, tag = item.rsplit("/", 1)
            row = self.word_to_row.get(word)
            if row is None:  # out of vocabulary: 'unk' vector, class OTHER
                row, tag = self.word_to_row["unk"], "OTHER"
            else:
                tag = next((vip for vip, ws in VIP_WORDS.items() if word in ws), tag)
            words[i] = self.vectors[row]
            pos[i, _POS_INDEX.get(tag, _POS_INDEX["OTHER"])] = 1.0
        return words, pos, length

    def batch(self, tokens: list[str]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Token fields of B captions → word_emb (B, 22, 300), pos_onehot (B, 22, 15), lengths (B,)."""
        if isinstance(tokens, str) or not all(isinstance(t, str) for t in tokens):
            raise InputError("tokens", "expected a list of word/POS strings, one per caption")
        out = [self.vectorize(t, where=f"tokens[{i}]") for i, t in enumerate(tokens)]
        words = torch.from_numpy(np.stack([o[0] for o in out])) if out else torch.zeros(0, MAX_TEXT_LEN + 2, WORD_DIM)
        pos = torch.from_numpy(np.stack([o[1] for o in out])) if out else torch.zeros(0, MAX_TEXT_LEN + 2, 15)
        return words, pos, torch.tensor([o[2] for o in out], dtype=torch.int64)
