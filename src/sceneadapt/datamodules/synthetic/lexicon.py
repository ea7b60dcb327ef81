"""Closed word -> (lemma, POS) lexicon for the caption templates (spaCy-style universal tags as
in HumanML3D's token field, docs/facts.md §1.5 and §5.1; NOUN/VERB lemmatised except "left")."""

from __future__ import annotations

_VERBS = {  # lemma: inflected forms used by the templates
    "walk": "walks walking walk", "jog": "jogs jogging", "run": "runs running", "sprint": "sprints",
    "step": "steps", "move": "moves moving move", "sidestep": "sidesteps", "shuffle": "shuffles",
    "sneak": "sneaks", "crouch": "crouching crouched", "bend": "bends bent", "turn": "turns turning",
    "rotate": "rotates", "spin": "spins spinning", "make": "makes", "circle": "circles",
    "zigzag": "zigzags", "change": "changing", "stop": "stops stopping", "keep": "keeps keeping",
    "pause": "pauses", "continue": "continues", "stand": "stands standing", "come": "comes",
    "back": "backing", "march": "marches marching", "lift": "lifts lifting", "jump": "jumps jumping",
    "leap": "leaps", "hop": "hops hopping", "squat": "squats squatting", "lunge": "lunges lunging",
    "kick": "kicks kicking", "punch": "punches punching", "throw": "throws", "box": "boxes",
    "wave": "waves waving", "raise": "raises raising raised", "clap": "claps clapping",
    "put": "puts", "lower": "lowers", "stretch": "stretches stretching stretched", "lean": "leans",
    "bow": "bows bowing", "do": "does doing", "spread": "spreading", "look": "looks looking look",
    "hold": "holding", "take": "takes",
}
_NOUNS = {
    "person": "person", "man": "man", "woman": "woman", "figure": "figure", "human": "human",
    "someone": None, "line": "line", "step": "steps", "meter": "meters", "degree": "degrees",
    "circle": "circle", "zigzag": "zigzag", "pattern": "pattern", "direction": "direction",
    "time": "times", "stop": "stop", "way": "way", "start": "start", "place": "place", "spot": "spot",
    "knee": "knees", "leg": "leg legs", "foot": "foot feet", "arm": "arm arms", "hand": "hand hands",
    "hip": "hips", "head": "head", "chest": "chest", "waist": "waist", "side": "sides",
    "squat": "squat squats", "lunge": "lunge lunges", "kick": "kick", "punch": "punch punches", "turn": "turn",
    "bow": "bow", "jack": "jack jacks", "pace": "pace", "front": "front",
}
_CLOSED = {
    "DET": "a the both several", "PRON": "someone his her their its them",
    "ADP": "in to at into on of with above along over about", "AUX": "is", "PART": "not",
    "CCONJ": "and", "SCONJ": "while",
    "ADV": ("forward forwards backward backwards sideways ahead straight slowly quickly briskly "
            "leisurely steadily then again around back up down out still low high deeply upward "
            "once twice fast clockwise counterclockwise"),
    "ADJ": "left right normal slow full small large slight deep",
    "NUM": ("zero one two three four five six seven eight nine ten eleven twelve thirteen fourteen "
            "fifteen sixteen seventeen eighteen nineteen twenty thirty forty ninety hundred"),
    "INTJ": "hello",
}

LEXICON: dict[str, tuple[str, str]] = {}
for _pos, _words in _CLOSED.items():
    for _w in _words.split():
        LEXICON[_w] = (_w, _pos)
for _lemma, _forms in _NOUNS.items():
    for _w in (_forms or _lemma).split():
        LEXICON.setdefault(_w, (_lemma, "NOUN"))
for _lemma, _forms in _VERBS.items():
    for _w in _forms.split():
        LEXICON[_w] = (_lemma, "VERB")
# a few words whose tag depends on the template, fixed to their usual reading there
LEXICON["left"] = ("left", "ADJ")
LEXICON["jumping"] = ("jumping", "ADJ")  # "jumping jacks" (also "jumping forward": keep one tag)
LEXICON["crouched"] = ("crouch", "VERB")
LEXICON["bent"] = ("bend", "VERB")
LEXICON["fast"] = ("fast", "ADV")
LEXICON["back"] = ("back", "ADV")
LEXICON["backing"] = ("back", "VERB")
LEXICON["someone"] = ("someone", "PRON")
LEXICON["still"] = ("still", "ADV")
