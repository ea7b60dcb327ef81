"""Text–scene–motion triplets from the embedded world: template captions of the actions placed in a clip.

The paper's feed-forward baselines (Table 1: MDM + ControlNet, MDM + SceneCo) train on HUMANISE, whose
captions are synthetic too: written from the action placed in the scene ("walk to the chair", "sit on the
bed"). The embedded world's generator records what it placed in each scene sequence
(``trumans/actions.json``: walks with the kind of furniture they end at, in-place actions by family; written
by :mod:`sceneadapt.datamodules.synthetic.writer_trumans`), and :func:`window_caption` writes one caption per
clip from the events its window holds, e.g. "a person walks to the table and waves". The captions are
synthetic, few and regular, the limited semantic coverage the paper attributes to such triplets
(docs/data.md, "Text–scene–motion triplets").
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import numpy as np

from sceneadapt.errors import InputError

ACTIONS_FILE = "actions.json"

# one verb phrase per in-place action family the generator places (writer_trumans.SCENE_ACTIONS)
ACTION_PHRASES = {
    "wave": "waves", "clap": "claps", "raise_arms": "raises both arms", "stretch": "stretches",
    "bow": "bows", "look_around": "looks around", "punch": "punches", "stand": "stands still",
    "kick": "kicks", "jump_in_place": "jumps in place", "jumping_jacks": "does jumping jacks",
}
Event = tuple[str, int, int, str]  # (kind "walk" | "action", first frame, end frame, piece kind or family)


def read_placed_actions(trumans_root: str | Path) -> dict[str, list[Event]]:
    """``seg_name -> events`` (frames of the sequence, the release's frame rate) from ``actions.json``;
    a world without the file, or a malformed one, is an :class:`InputError` naming it."""
    path = Path(trumans_root) / ACTIONS_FILE
    if not path.is_file():
        raise InputError(path, "not found: triplet captions (captions: actions) are written from the actions the world "
                               "generator placed, and this world does not record them (write it again with sceneadapt synth)")
    try:
        seqs = json.loads(path.read_text())["sequences"]
        return {str(name): [(str(k), int(a), int(b), str(w)) for k, a, b, w in events] for name, events in seqs.items()}
    except (json.JSONDecodeError, KeyError, TypeError, ValueError, AttributeError) as e:
        raise InputError(path, f"not a placed-actions file ({type(e).__name__}: {e})") from None


def _phrase(kind: str, what: str, ends_inside: bool) -> str:
    if kind == "walk":
        if not what:
            return "walks across the room"
        return f"walks to the {what}" if ends_inside else f"walks towards the {what}"
    return ACTION_PHRASES.get(what, what.replace("_", " "))


def window_caption(events: Sequence[Event], start: int, stop: int) -> str:
    """The caption of frames ``[start, stop)``: the events at least half inside the window (or covering half
    of it), in order, repeats merged; a window holding none stands still."""
    phrases: list[str] = []
    for kind, a, b, what in events:
        overlap = min(b, stop) - max(a, start)
        if overlap <= 0 or overlap < 0.5 * min(b - a, stop - start):
            continue
        p = _phrase(kind, what, b <= stop)
        if not phrases or phrases[-1] != p:
            phrases.append(p)
    if not phrases:
        return "a person stands still"
    if len(phrases) == 1:
        return f"a person {phrases[0]}"
    if len(phrases) == 2:
        return f"a person {phrases[0]} and {phrases[1]}"
    return f"a person {', '.join(phrases[:-1])}, then {phrases[-1]}"


def clip_captions(trumans_root: str | Path, seg_names: Sequence[str], frame_ids: np.ndarray, span: int) -> list[str]:
    """One caption per clip: clip ``i`` covers frames ``[frame_ids[i], frame_ids[i] + span]`` of ``seg_names[i]``
    (mirrored copies share their source's caption: no caption says left or right)."""
    placed = read_placed_actions(trumans_root)
    missing = sorted({str(n) for n in seg_names} - set(placed))
    if missing:
        raise InputError(Path(trumans_root) / ACTIONS_FILE, f"has no events for sequences {missing[:4]}"
                                                            f"{'...' if len(missing) > 4 else ''} (a file of another world?)")
    return [window_caption(placed[str(n)], int(f), int(f) + span + 1) for n, f in zip(seg_names, frame_ids)]
