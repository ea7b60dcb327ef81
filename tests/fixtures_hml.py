"""Write a small directory in the HumanML3D release layout, for DataModule tests.

``write_hml_dir(dest, sample_dir)`` builds 12 clips from the two real sample clips
(``012314``: 170 frames, ``000612``: 199 frames): windows of several lengths, half of them with a
little Gaussian noise on the continuous channels (σ = 1 % of the released Std), "M"-prefixed ids
for a third of them (as the release names its mirrored copies; these are *not* mirrored motions),
generated captions with spaCy-style ``word/POS`` tokens, two sub-segment lines (one kept, one too
short), one clip shorter than 40 frames, the split files and a copy of the released Mean/Std.

Other helpers reuse it: ``from fixtures_hml import write_hml_dir`` (``tests/`` is on sys.path).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

CAPTIONS = [
    ("a person walks forward", "a/DET person/NOUN walk/VERB forward/ADV"),
    ("someone turns around and walks back", "someone/PRON turn/VERB around/ADV and/CCONJ walk/VERB back/ADV"),
    ("a man waves his right hand", "a/DET man/NOUN wave/VERB his/DET right/ADJ hand/NOUN"),
    ("the person jumps up twice", "the/DET person/NOUN jump/VERB up/ADV twice/ADV"),
    ("a person steps to the left", "a/DET person/NOUN step/VERB to/ADP the/DET left/NOUN"),
    ("a figure squats down slowly", "a/DET figure/NOUN squat/VERB down/ADV slowly/ADV"),
    ("a person raises both arms", "a/DET person/NOUN raise/VERB both/DET arm/NOUN"),
    ("someone jogs in a small circle", "someone/PRON jog/VERB in/ADP a/DET small/ADJ circle/NOUN"),
    ("a woman kicks with her left leg", "a/DET woman/NOUN kick/VERB with/ADP her/DET left/ADJ leg/NOUN"),
    ("the man bows and stands still", "the/DET man/NOUN bow/VERB and/CCONJ stand/VERB still/ADV"),
]

# (source index, window length) per clip; 0 -> 012314 (170 frames), 1 -> 000612 (199 frames)
CLIP_PLAN = [
    (0, 170), (1, 199), (0, 120), (1, 64), (0, 96), (1, 180), (0, 40), (1, 150), (0, 88), (1, 199), (0, 132), (1, 44)
]  # fmt: skip


@dataclass
class HmlFixture:
    root: Path
    splits: dict[str, list[str]]
    lengths: dict[str, int]  # clip id -> frames
    captions: dict[str, list[str]]  # clip id -> whole-clip captions
    segments: dict[str, tuple[int, int, str]] = field(default_factory=dict)  # "<id>@<line>" -> (start, end, caption)
    short: list[str] = field(default_factory=list)  # ids shorter than 40 frames (skipped)


def text_line(caption: str, tokens: str, start: float = 0.0, end: float = 0.0) -> str:
    return f"{caption}#{tokens}#{start}#{end}"


def write_hml_dir(dest: Path, sample_dir: Path, seed: int = 0) -> HmlFixture:
    """Write the fixture corpus under ``dest`` (see module docstring); returns what was written."""
    rng = np.random.default_rng(seed)
    sources = [np.load(sample_dir / "new_joint_vecs" / f"{n}.npy") for n in ("012314", "000612")]
    std = np.load(sample_dir / "Std.npy")
    (dest / "new_joint_vecs").mkdir(parents=True, exist_ok=True)
    (dest / "texts").mkdir(exist_ok=True)
    np.save(dest / "Mean.npy", np.load(sample_dir / "Mean.npy"))
    np.save(dest / "Std.npy", std)

    fx = HmlFixture(root=dest, splits={}, lengths={}, captions={})
    ids = []
    for i, (src, length) in enumerate(CLIP_PLAN):
        name = f"{'M' if i % 3 == 2 else ''}{i:06d}"
        clip = sources[src]
        start = int(rng.integers(0, len(clip) - length + 1))
        window = clip[start : start + length].astype(np.float32).copy()
        if i % 2 == 1:
            window[:, :259] += (0.01 * std[:259] * rng.standard_normal((length, 259))).astype(np.float32)
        np.save(dest / "new_joint_vecs" / f"{name}.npy", window)
        picks = rng.choice(len(CAPTIONS), size=1 + i % 3, replace=False)
        lines = [text_line(*CAPTIONS[p]) for p in picks]
        fx.captions[name] = [CAPTIONS[p][0] for p in picks]
        if i == 0:  # a kept sub-segment (50 frames) and one too short (20 frames)
            lines += [text_line(*CAPTIONS[3], 0.0, 2.5), text_line(*CAPTIONS[4], 0.5, 1.5)]
            fx.segments[f"{name}@{len(lines) - 1}"] = (0, 50, CAPTIONS[3][0])
        if i == 1:
            lines.append(text_line(*CAPTIONS[7], 1.0, 4.0))
            fx.segments[f"{name}@{len(lines)}"] = (20, 80, CAPTIONS[7][0])
        (dest / "texts" / f"{name}.txt").write_text("\n".join(lines) + "\n")
        fx.lengths[name] = length
        ids.append(name)

    short = "009999"
    np.save(dest / "new_joint_vecs" / f"{short}.npy", sources[0][:30].copy())
    (dest / "texts" / f"{short}.txt").write_text(text_line(*CAPTIONS[0]) + "\n")
    fx.short = [short]
    fx.lengths[short] = 30

    fx.splits = {"train": ids[:8] + [short], "val": ids[8:10], "test": ids[10:]}
    for split, names in fx.splits.items():
        (dest / f"{split}.txt").write_text("\n".join(names) + "\n")
    return fx
