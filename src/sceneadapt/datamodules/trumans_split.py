"""Which TRUMANS sequences are train, val and test: the one rule the DataModule and the evaluation set share.

``split_by`` (the DataModule's option, the evaluation set's ``--split-by``):

- ``"sequence"``: ``<root>/{train,val,test}.txt`` listing ``seg_name``s when the folder has any (a
  sequence may be listed in more than one); otherwise each sequence goes by a stable hash of its name
  (:func:`hash_split`, ``val_fraction`` / ``test_fraction``), an ``_augment`` copy with its original.
  Every room then appears in training.
- ``"room"``: whole rooms (``scene_list`` entries; a sequence's room is its ``scene_flag``) go to one split,
  so val and test rooms are rooms the model never saw. ``<root>/{train,val,test}_rooms.txt`` (one room
  name a line) decide when any of them is present: a room of the release listed in none of them, or in
  two, is an :class:`~sceneadapt.errors.InputError` naming the file and the room. Otherwise rooms go by
  a stable hash of their name with the same fractions (:func:`room_hash_split`), then a deterministic
  fix-up guarantees that with at least 3 rooms val gets at least one room and test at least one (at least
  two with :data:`AUTO_MIN_ROOMS` or more rooms, so that the evaluation's other-room control,
  :func:`sceneadapt.eval.scenes.other_room_partners`, has another held-out room to use).
- ``"auto"`` (default): the room files when present; else the sequence files when present (as before);
  else ``"room"`` when the release has at least :data:`AUTO_MIN_ROOMS` rooms, ``"sequence"`` below (a
  world of 1–2 rooms has no room to spare; real TRUMANS has 100).
"""

from __future__ import annotations

import hashlib
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Sequence

from sceneadapt.errors import InputError

SPLITS = ("train", "val", "test")
SPLIT_BY = ("auto", "sequence", "room")
SplitBy = Literal["auto", "sequence", "room"]
AUTO_MIN_ROOMS = 10  # "auto" splits by room from this many rooms on
AUGMENT_SUFFIX = "_augment"  # the release probably carries augmented copies under this suffix (docs/facts.md §4.1)


def room_file(split: str) -> str:
    """The room list file name of ``split`` (``test`` -> ``test_rooms.txt``)."""
    return f"{split}_rooms.txt"


def _unit(key: str) -> float:
    """A stable number in [0, 1) from ``key`` (blake2b; the same on every machine and run)."""
    return int.from_bytes(hashlib.blake2b(key.encode("utf-8"), digest_size=8).digest(), "little") / 2.0**64


def _by_fraction(u: float, val_fraction: float, test_fraction: float) -> str:
    return "val" if u < val_fraction else "test" if u < val_fraction + test_fraction else "train"


def hash_split(seg_name: str, val_fraction: float, test_fraction: float) -> str:
    """``"train" | "val" | "test"`` from a stable hash of the sequence name, with a trailing ``_augment``
    removed so that a sequence and its augmented copy land in the same split."""
    key = seg_name[: -len(AUGMENT_SUFFIX)] if seg_name.endswith(AUGMENT_SUFFIX) else seg_name
    return _by_fraction(_unit(key), val_fraction, test_fraction)


def room_hash_split(rooms: Sequence[str], val_fraction: float, test_fraction: float) -> dict[str, str]:
    """Room name -> split, by a stable hash of the name, then the guarantee of the module docstring.

    The fix-up, in the order val then test: a split short of its minimum takes, from the other split with
    the most rooms (train first on ties) that has rooms to spare, its room of the smallest hash.
    """
    rooms = sorted(set(rooms))
    u = {r: _unit(r) for r in rooms}
    out = {r: _by_fraction(u[r], val_fraction, test_fraction) for r in rooms}
    n = len(rooms)
    least = {"train": 1, "val": 1 if n >= 3 else 0, "test": (2 if n >= AUTO_MIN_ROOMS else 1) if n >= 3 else 0}
    for split in ("val", "test"):
        while sum(s == split for s in out.values()) < least[split]:
            count = {s: sum(v == s for v in out.values()) for s in SPLITS}
            donors = [s for s in SPLITS if s != split and count[s] > least[s]]
            if not donors:
                break
            donor = max(donors, key=lambda s: (count[s], s == "train"))
            room = min((r for r in rooms if out[r] == donor), key=lambda r: (u[r], r))
            out[room] = split
    return out


def write_room_files(root: str | Path, rooms: dict[str, str]) -> dict[str, int]:
    """Write ``<root>/{train,val,test}_rooms.txt`` from ``rooms`` (room -> split), each atomically, sorted;
    returns the rooms per split."""
    from sceneadapt.io import atomic_write

    root = Path(root)
    counts = {}
    for split in SPLITS:
        names = sorted(r for r, s in rooms.items() if s == split)
        with atomic_write(root / room_file(split), "w") as f:
            f.write("".join(f"{n}\n" for n in names))
        counts[split] = len(names)
    return counts


def read_room_files(root: str | Path, rooms: Sequence[str]) -> dict[str, str] | None:
    """Room -> split from ``<root>/{train,val,test}_rooms.txt``, or None when none of them exists. A missing
    one of the three lists no room; names the release does not have are ignored with a warning."""
    root = Path(root)
    paths = {s: root / room_file(s) for s in SPLITS}
    if not any(p.is_file() for p in paths.values()):
        return None
    have, out, where = set(rooms), {}, {}
    for split, path in paths.items():
        if not path.is_file():
            continue
        for name in path.read_text(encoding="utf-8").split("\n"):
            name = name.strip()
            if not name or name not in have:
                if name:
                    warnings.warn(f"{path}: room {name!r} is not in the release's scene_list.npy; ignored", stacklevel=3)
                continue
            if name in out and out[name] != split:
                raise InputError(path, f"room {name!r} is also listed in {where[name].name} (a room belongs to one split)")
            out[name], where[name] = split, path
    missing = [r for r in rooms if r not in out]
    if missing:
        first = next(p for p in paths.values() if p.is_file())
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        raise InputError(first, f"room {missing[0]!r} of scene_list.npy is listed in none of "
                                f"{', '.join(room_file(s) for s in SPLITS)}{more}")
    return out


@dataclass(frozen=True)
class SplitRule:
    """A resolved split rule: ``by`` ``"sequence" | "room"``, ``source`` ``"hash" | "files"``."""

    by: str
    source: str
    val_fraction: float
    test_fraction: float
    rooms: dict[str, str] = field(default_factory=dict)  # room -> split (by == "room")
    listed: dict[str, frozenset] = field(default_factory=dict)  # split -> seg_names (sequence files)

    def in_split(self, seg_name: str, room: str, split: str) -> bool:
        """Whether the sequence ``seg_name`` recorded in ``room`` belongs to ``split``."""
        if self.by == "room":
            return self.rooms.get(room) == split
        if self.source == "files":
            return seg_name in self.listed[split]
        return hash_split(seg_name, self.val_fraction, self.test_fraction) == split

    def rooms_of(self, split: str) -> list[str]:
        """The rooms of ``split`` (sorted) under a room rule; a sequence rule holds no room out (empty)."""
        return sorted(r for r, s in self.rooms.items() if s == split)

    def describe(self) -> dict:
        """JSON-ready record: the rule, and each split's rooms under a room rule."""
        out = {"by": self.by, "source": self.source, "val_fraction": self.val_fraction, "test_fraction": self.test_fraction}
        if self.by == "room":
            out["rooms"] = {s: self.rooms_of(s) for s in SPLITS}
        return out


def check_split_by(split_by: str) -> str:
    if split_by not in SPLIT_BY:
        raise InputError("split_by", f"must be one of {' | '.join(SPLIT_BY)}, got {split_by!r}")
    return split_by


def split_rule(root: str | Path, rooms: Sequence[str], split_by: str = "auto", val_fraction: float = 0.05,
               test_fraction: float = 0.05) -> SplitRule:
    """The rule of the module docstring for the release at ``root`` whose ``scene_list`` is ``rooms``."""
    check_split_by(split_by)
    root, rooms = Path(root), [str(r) for r in rooms]
    fractions = dict(val_fraction=float(val_fraction), test_fraction=float(test_fraction))
    if split_by in ("auto", "room"):
        listed_rooms = read_room_files(root, rooms)
        if listed_rooms is not None:
            return SplitRule("room", "files", rooms=listed_rooms, **fractions)
    seq_files = {s: root / f"{s}.txt" for s in SPLITS}
    has_seq_files = any(p.is_file() for p in seq_files.values())
    if split_by == "room" or (split_by == "auto" and not has_seq_files and len(set(rooms)) >= AUTO_MIN_ROOMS):
        return SplitRule("room", "hash", rooms=room_hash_split(rooms, val_fraction, test_fraction), **fractions)
    if has_seq_files:
        listed = {s: frozenset(p.read_text(encoding="utf-8").split()) if p.is_file() else frozenset() for s, p in seq_files.items()}
        return SplitRule("sequence", "files", listed=listed, **fractions)
    return SplitRule("sequence", "hash", **fractions)
