"""Paraphrased captions for the action families and the HumanML3D ``word/POS`` token field.

Each family has several templates; :func:`captions_for` fills 3-4 different ones from a clip's
slots. :func:`tokens` reproduces the shape of HumanML3D's spaCy field (docs/facts.md §1.5:
lower-case alphabetic words, NOUN/VERB lemmatised except "left") from a closed lexicon
(:mod:`~sceneadapt.datamodules.synthetic.lexicon`) that covers every template word.
"""

from __future__ import annotations

import re

import numpy as np

from sceneadapt.datamodules.synthetic.lexicon import LEXICON

SUBJECTS = (("a person", "his"), ("a man", "his"), ("a woman", "her"), ("someone", "their"),
            ("the person", "his"), ("a figure", "its"), ("the man", "his"), ("a human", "their"))
NUMBER = ("zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten",
          "eleven", "twelve", "thirteen", "fourteen", "fifteen", "sixteen", "seventeen", "eighteen",
          "nineteen", "twenty", "thirty", "forty")
TIMES = {1: "once", 2: "twice"}
_SINGULAR = {"times": "once", "squats": "one squat", "lunges": "one lunge", "punches": "one punch",
             "jumping jacks": "one jumping jack", "stops": "one stop"}

SPEED = {"slow": ("slowly", "at a slow pace", "leisurely"), "fast": ("quickly", "briskly", "fast"),
         "normal": ("", "steadily", "at a normal pace")}
OVERLAY = {
    "none": ("",),
    "wave_left": ("while waving {P} left hand", "waving {P} left hand"),
    "wave_right": ("while waving {P} right hand", "waving {P} right hand"),
    "raise_both": ("with both arms raised", "holding {P} arms up above {P} head"),
    "hands_on_hips": ("with {P} hands on {P} hips", "keeping {P} hands on {P} hips"),
    "arms_out": ("with {P} arms stretched out to the sides", "holding {P} arms out"),
}

TEMPLATES: dict[str, tuple[str, ...]] = {
    "walk": ("{S} walks forward {speed} {over}", "{S} walks {speed} in a straight line {over}",
             "{S} is walking forward {dist} {over}", "{S} takes {steps} steps forward {over}",
             "walking forward {speed} {over}"),
    "jog": ("{S} jogs forward {over}", "{S} is jogging {speed} in a straight line",
            "{S} jogs {dist}", "jogging forward {speed}"),
    "run": ("{S} runs forward {speed}", "{S} is running straight ahead", "{S} sprints forward {dist}",
            "running fast in a straight line"),
    "walk_backwards": ("{S} walks backwards {speed} {over}", "{S} is walking backward {dist}",
                       "{S} steps back several times {over}", "{S} moves backwards slowly"),
    "sidestep_left": ("{S} sidesteps to the left {over}", "{S} steps sideways to {P} left",
                      "{S} shuffles to the left", "moving sideways to the left {dist}"),
    "sidestep_right": ("{S} sidesteps to the right {over}", "{S} steps sideways to {P} right",
                       "{S} shuffles to the right", "moving sideways to the right {dist}"),
    "crouch_walk": ("{S} walks forward while crouching", "{S} sneaks forward crouched low",
                    "{S} walks bent over with knees bent", "a crouching person walks forward {dist}"),
    "turn_left": ("{S} turns {angle} to the left {over}", "{S} turns to {P} left in place",
                  "standing still {S} turns left {angle}", "{S} rotates to the left"),
    "turn_right": ("{S} turns {angle} to the right {over}", "{S} turns to {P} right in place",
                   "standing still {S} turns right {angle}", "{S} rotates to the right"),
    "spin": ("{S} spins around {turns} to the {dir}", "{S} turns around in a full circle {turns}",
             "{S} spins in place", "spinning {turns} to the {dir}"),
    "walk_turn": ("{S} walks forward and then turns {dir} {over}", "{S} walks and turns {angle} to the {dir}",
                  "{S} walks ahead then makes a {dir} turn", "walking forward then turning {dir}"),
    "circle": ("{S} walks in a circle {clock} {over}", "{S} walks around in a {size} circle to the {dir}",
               "{S} is walking {speed} in a circle", "{S} circles {clock}", "walking in a circle turning {dir}"),
    "zigzag": ("{S} walks in a zigzag", "{S} walks forward in a zigzag pattern",
               "{S} zigzags forward changing direction {count} times", "walking in a zigzag line"),
    "stop_and_go": ("{S} walks forward stops and then keeps walking", "{S} walks stops {times} and walks again",
                    "{S} walks pauses and continues walking", "walking with {count} stops along the way"),
    "walk_stop": ("{S} walks forward and stops", "{S} walks {dist} and then stands still",
                  "{S} walks and comes to a stop", "walking forward then stopping"),
    "forward_back": ("{S} walks forward then walks backwards", "{S} steps forward and then back",
                     "{S} walks forward and backward", "walking forward then backing up to the start"),
    "march_in_place": ("{S} marches in place {over}", "{S} marches on the spot lifting {P} knees high",
                       "{S} walks in place", "marching in place"),
    "jog_in_place": ("{S} jogs in place {over}", "{S} runs on the spot", "{S} is jogging in place",
                     "jogging on the spot"),
    "jump_in_place": ("{S} jumps up {times}", "{S} jumps in place {count} times", "{S} hops up and down with both feet",
                      "jumping straight up {times}"),
    "jump_forward": ("{S} jumps forward {times}", "{S} leaps forward {count} times", "{S} jumps ahead with both feet",
                     "jumping forward {times}"),
    "hop": ("{S} hops on {P} {side} leg", "{S} hops {count} times on {P} {side} foot",
            "{S} jumps on one leg", "hopping on the {side} leg"),
    "squat": ("{S} squats down {times}", "{S} does {count} squats", "{S} squats down and stands back up",
              "squatting {times}"),
    "lunge": ("{S} lunges forward with {P} {side} leg", "{S} does {count} lunges with the {side} leg",
              "{S} steps forward into a lunge", "lunging forward {times}"),
    "kick": ("{S} kicks with {P} {side} leg", "{S} kicks forward {times} with the {side} foot",
             "{S} does a {side} kick", "kicking {times} with the {side} leg"),
    "punch": ("{S} punches {arms}", "{S} throws {count} punches", "{S} boxes punching forward {arms}",
              "punching forward {count} times"),
    "wave": ("{S} waves {hand}", "{S} raises {hands} and waves", "{S} waves hello {hand}",
             "waving {hand}"),
    "clap": ("{S} claps {P} hands", "{S} claps {count} times", "{S} is clapping {P} hands in front of {P} chest",
             "clapping hands {count} times"),
    "raise_arms": ("{S} raises {arms} {where}", "{S} lifts {arms} {where} and lowers them",
                   "{S} puts {arms} {where}", "raising {arms} {where}"),
    "stretch": ("{S} stretches {P} arms above {P} head {lean}", "{S} raises both arms and stretches {lean}",
                "{S} stretches upward {lean}", "stretching with arms over the head"),
    "bow": ("{S} bows {deeply}", "{S} bends forward at the waist and stands back up", "{S} takes a {deep} bow",
            "bowing forward"),
    "jumping_jacks": ("{S} does jumping jacks", "{S} does {count} jumping jacks", "{S} jumps spreading {P} arms and legs",
                      "doing jumping jacks"),
    "look_around": ("{S} looks around", "{S} stands and looks left and right", "{S} turns {P} head to look around",
                    "looking around {times}"),
    "stand": ("{S} stands still {over}", "{S} is standing in place {over}", "{S} stands and does not move {over}",
              "standing still {over}"),
}


def _num(n: int) -> str:
    n = int(n)
    if n < 21:
        return NUMBER[n]
    return NUMBER[20 + min(2, (n - 20) // 10)] if n % 10 == 0 or n > 40 else NUMBER[20 + (n - 20) // 10] + " " + NUMBER[n % 10]


def _fill(template: str, slots: dict, subj: tuple[str, str], rng: np.random.Generator) -> str:
    S, P = subj
    dist = float(slots.get("distance", 0.0))
    count = int(slots.get("count", 1))
    side = str(slots.get("side", "right"))
    arms = {"both": f"both {P} arms" if rng.random() < 0.5 else "both arms", "left": f"{P} left arm",
            "right": f"{P} right arm"}.get(side, "")
    if "punch" in template and side in ("left", "right"):
        arms = f"with {P} {side} hand"
    elif "punch" in template:
        arms = "with both hands"
    hands = {"both": "both hands", "left": f"{P} left hand", "right": f"{P} right hand"}.get(side, "")
    hand = {"both": "with both hands", "left": f"with {P} left hand", "right": f"with {P} right hand"}.get(side, "")
    fields = {
        "S": S, "P": P,
        "speed": str(rng.choice(SPEED[slots.get("speed", "normal")])),
        "over": str(rng.choice(OVERLAY[slots.get("overlay", "none")])).replace("{P}", P),
        "dist": f"about {_num(max(1, round(dist)))} meters" if dist >= 0.5 else "",
        "steps": _num(int(np.clip(round(dist / 0.7), 2, 40))),
        "count": _num(count), "times": TIMES.get(count, f"{_num(count)} times"),
        "angle": {90: "ninety degrees", 135: "about one hundred thirty five degrees",
                  180: "around"}.get(int(slots.get("angle", 90)), ""),
        "dir": str(slots.get("direction", "left")),
        "clock": "counterclockwise" if slots.get("direction") == "left" else "clockwise",
        "size": "small" if float(slots.get("radius", 1.5)) < 1.3 else "large",
        "turns": "once" if int(slots.get("turns", 1)) == 1 else "twice",
        "side": side, "arms": arms, "hand": hand, "hands": hands,
        "where": {"up": "above the head", "sides": "out to the sides", "forward": "straight forward"}.get(
            str(slots.get("where", "up")), ""),
        "lean": {"left": "and leans to the left", "right": "and leans to the right"}.get(str(slots.get("lean")), ""),
        "deep": "deep" if slots.get("deep") else "slight", "deeply": "deeply" if slots.get("deep") else "",
    }
    text = template.format(**fields)
    for plural, single in _SINGULAR.items():  # "one squats" -> "one squat", "one times" -> "once"
        text = re.sub(rf"\bone {plural}\b", single, text)
    return re.sub(r"\s+", " ", text).strip() + "."


def captions_for(family: str, slots: dict, rng: np.random.Generator, n: int | None = None) -> list[str]:
    """3-4 distinct paraphrases (different templates and subjects) for one clip."""
    templates = TEMPLATES[family]
    n = int(rng.integers(3, 5)) if n is None else n
    picks = rng.permutation(len(templates))[:min(n, len(templates))]
    out = []
    for k in picks:
        subj = SUBJECTS[int(rng.integers(len(SUBJECTS)))]
        text = _fill(templates[int(k)], slots, subj, rng)
        out.append(text[0].upper() + text[1:] if rng.random() < 0.3 else text)
    return out


def tokens(caption: str) -> str:
    """HumanML3D token field: space-separated ``lemma/POS`` for the alphabetic words of ``caption``.
    Words outside the lexicon are tagged OTHER (the evaluators' fallback class)."""
    out = []
    for word in re.findall(r"[a-z]+", caption.lower()):
        lemma, pos = LEXICON.get(word, (word, "OTHER"))
        out.append(f"{lemma}/{pos}")
    return " ".join(out)


def text_line(caption: str) -> str:
    """One ``texts/<id>.txt`` line: ``caption#tokens#0.0#0.0`` (whole clip)."""
    if "#" in caption or "\n" in caption:
        raise ValueError(f"caption may not contain '#' or newlines: {caption!r}")
    return f"{caption}#{tokens(caption)}#0.0#0.0"
