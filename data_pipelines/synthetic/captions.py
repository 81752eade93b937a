"""Captions for synthetic clips: per-family phrasings whose numbers and sides match the motion.

Each family has verb-phrase templates in two groups. ``TRAIN`` templates are used by clips with
``split_phrasing == "train"``; ``RESERVED`` templates (the last group of every family, listed
below in ``RESERVED_TEMPLATES``) are used only by clips with ``split_phrasing == "test"``, so a
model can be tested on phrasings it never saw. Subject words ("a person", "someone", ...),
imperative form and the "then" connectors of multi-segment clips are shared by both groups.

Template syntax: ``^verbs`` marks a verb in the third person, turned into the imperative
("walk forward") for command-style captions; ``{n}`` a count (digits or words), ``{times}`` "once",
"twice", "3 times"; ``{poss}`` "their"/"his"/"her"/"your"; a leading ``[a,!b]`` means the template
only fits when flag a is set and flag b is not (flags are derived from the parameters, e.g.
"fast" only for fast runs).
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Sequence
from typing import Any

import numpy as np

Params = dict[str, Any]

_TEMPLATES: dict[str, tuple[list[str], list[str]]] = {
    "walk": (
        [
            "^walks forward",
            "^walks forward {n} steps",
            "^takes {n} steps forward",
            "^walks straight ahead",
            "[slow] ^strolls forward slowly",
            "[slow] ^walks slowly forward",
            "[fast] ^walks forward briskly",
            "[fast] ^walks quickly ahead",
            "[normal] ^walks forward at a steady pace",
            "^walks forward about {dist}",
            "^steps forward {times}",
            "^moves forward, taking {n} steps",
        ],
        [
            "^walks ahead for {n} steps",
            "^proceeds forward on foot",
            "[fast] ^hurries forward",
        ],
    ),
    "run": (
        [
            "^runs forward",
            "^takes {n} running steps",
            "[jog] ^jogs forward",
            "[jog] ^jogs ahead at an easy pace",
            "[fast] ^sprints forward",
            "[fast] ^runs forward quickly",
            "[!jog] ^runs straight ahead",
            "^runs ahead about {dist}",
            "^runs forward and then ^stops",
            "[fast] ^dashes forward",
            "^breaks into a run going forward",
        ],
        [
            "^runs a short distance forward",
            "[fast] ^races ahead",
            "[jog] ^trots forward",
        ],
    ),
    "walk_backward": (
        [
            "^walks backward",
            "^walks backwards {n} steps",
            "^takes {n} steps backward",
            "^steps back {times}",
            "^backs up",
            "^moves backward",
            "[slow] ^slowly backs away",
            "^walks in reverse",
            "^retreats {n} steps",
            "^walks backwards about {dist}",
            "[look] ^walks backward, looking over {poss} shoulder",
        ],
        [
            "^backs away {n} steps",
            "^reverses {n} paces",
            "^paces backward {n} steps",
        ],
    ),
    "side_step": (
        [
            "^side-steps to the {dir}",
            "^side-steps {times} to the {dir}",
            "^steps sideways to the {dir}",
            "^shuffles to the {dir}",
            "^takes {n} steps to the {dir}",
            "^moves sideways to {poss} {dir}",
            "^sidesteps {dir}",
            "^steps to the {dir} {times}",
            "^shuffles sideways {n} steps to the {dir}",
            "^moves {n} steps sideways to the {dir}",
        ],
        [
            "^slides sideways to the {dir}",
            "^steps laterally to the {dir} {times}",
            "^shifts {n} steps to {poss} {dir}",
        ],
    ),
    "turn": (
        [
            "^turns {dir}",
            "^turns {dir} about {deg} degrees",
            "^turns to the {dir}",
            "^turns {deg} degrees to the {dir}",
            "^rotates {dir} by about {deg} degrees",
            "[around] ^turns around",
            "[around] ^turns all the way around to the {dir}",
            "[quarter] ^makes a quarter turn to the {dir}",
            "^pivots to the {dir}",
            "^turns in place to the {dir}",
            "^changes direction, turning {dir} about {deg} degrees",
            "[small] ^turns slightly to the {dir}",
        ],
        [
            "^swivels {deg} degrees to the {dir}",
            "^faces {dir} by turning about {deg} degrees",
            "[around] ^turns back around",
        ],
    ),
    "spin": (
        [
            "^spins around",
            "^spins around {times}",
            "[one] ^does a full spin",
            "^spins to the {dir} {times}",
            "^spins in place",
            "[one] ^turns a full circle",
            "[two] ^spins around twice",
            "^twirls around {times}",
            "[two] ^does {n} full turns to the {dir}",
            "^spins on one foot",
            "[one] ^spins all the way around to the {dir}",
        ],
        [
            "^pirouettes {times}",
            "[one] ^rotates a full 360 degrees",
            "^whirls around {times}",
        ],
    ),
    "crouch_walk": (
        [
            "^walks forward while crouching",
            "^crouch-walks forward",
            "^sneaks forward in a crouch",
            "^walks crouched down",
            "^takes {n} crouched steps forward",
            "^moves forward bent low",
            "^crouches and ^walks forward {n} steps",
            "^creeps forward",
            "^walks low to the ground",
            "^sneaks forward {n} steps",
            "^walks forward hunched over",
        ],
        [
            "^tiptoes forward in a low crouch",
            "^prowls forward {n} steps",
            "^stalks forward crouching",
        ],
    ),
    "jump_in_place": (
        [
            "^jumps in place",
            "[one] ^jumps up once",
            "^jumps {times}",
            "^jumps up and down {times}",
            "^hops in place {times}",
            "[high] ^jumps high in the air",
            "[many] ^jumps repeatedly",
            "^jumps straight up",
            "[many] ^does {n} vertical jumps",
            "[one] ^does a vertical jump",
            "^leaps up {times}",
            "^bends {poss} knees and ^jumps {times}",
        ],
        [
            "^springs up {times}",
            "[high] ^leaps high {times}",
            "^bounces up {times} on both feet",
        ],
    ),
    "jump_forward": (
        [
            "^jumps forward",
            "^jumps forward about {dist}",
            "^leaps forward",
            "^does a standing long jump",
            "[far] ^jumps far forward",
            "[short] ^hops forward a little",
            "^jumps ahead with both feet",
            "^leaps ahead about {dist}",
            "^jumps forward and ^lands on both feet",
            "^swings {poss} arms and ^jumps forward",
        ],
        [
            "^bounds forward",
            "^springs forward about {dist}",
            "[far] ^makes a long jump forward",
        ],
    ),
    "jumping_jacks": (
        [
            "^does jumping jacks",
            "^does {n} jumping jacks",
            "^performs {n} jumping jacks",
            "^jumps {times}, spreading {poss} arms and legs",
            "^does star jumps",
            "^does {n} star jumps",
            "^jumps {n} times, swinging {poss} arms overhead",
            "^exercises with {n} jumping jacks",
            "^does a set of {n} jumping jacks",
            "^jumps out and in {times} with {poss} arms going up and down",
        ],
        [
            "^performs star jumps {times}",
            "^completes {n} jumping jacks",
            "^hops, opening and closing {poss} arms and legs {times}",
        ],
    ),
    "squat": (
        [
            "^squats down",
            "^squats {times}",
            "[many] ^does {n} squats",
            "[one] ^does a squat",
            "^squats down and ^stands back up",
            "[deep] ^does a deep squat",
            "^bends {poss} knees and ^lowers down {times}",
            "[arms_forward] ^squats with {poss} arms held out in front",
            "^crouches down and ^rises {times}",
            "[many] ^performs {n} squats",
            "[hips] ^squats with {poss} hands on {poss} hips",
        ],
        [
            "^drops into a squat {times}",
            "[many] ^does {n} knee bends",
            "^lowers {poss} hips and ^rises again",
        ],
    ),
    "kick": (
        [
            "^kicks with the {side} foot",
            "^kicks with {poss} {side} leg",
            "^kicks forward with the {side} foot",
            "[one] ^does a front kick with the {side} leg",
            "^kicks {times} with the {side} foot",
            "[high] ^kicks high with the {side} leg",
            "^lifts the {side} leg and ^kicks",
            "[many] ^does {n} kicks with the {side} leg",
            "^kicks out with {poss} {side} foot",
            "[one] ^kicks the air with the {side} foot",
        ],
        [
            "^snaps a kick forward with the {side} leg",
            "[many] ^kicks {n} times using the {side} foot",
            "^throws a kick with {poss} {side} foot",
        ],
    ),
    "punch": (
        [
            "[!alt] ^punches with the {side} hand",
            "[!alt] ^punches forward with {poss} {side} fist",
            "[!alt,many] ^throws {n} punches with the {side} hand",
            "[alt] ^punches with alternating hands",
            "[alt,many] ^throws {n} punches, alternating left and right",
            "^punches {times}",
            "[one] ^throws a punch",
            "^boxes, punching {times}",
            "^punches forward {times}",
            "[!alt] ^jabs with the {side} hand {times}",
            "^punches the air {times}",
            "[alt,many] ^throws left and right punches",
        ],
        [
            "[!alt] ^strikes forward with the {side} fist {times}",
            "^shadowboxes, punching {times}",
            "^punches straight ahead {times}",
        ],
    ),
    "wave": (
        [
            "^waves with the {side} hand",
            "^waves {poss} {side} hand",
            "^waves {times} with {poss} {side} hand",
            "^raises the {side} hand and ^waves",
            "^waves hello with the {side} hand",
            "^waves the {side} arm {times}",
            "^greets someone by waving {poss} {side} hand",
            "^waves goodbye with the {side} hand",
            "^lifts {poss} {side} arm and ^waves {times}",
            "^gives a wave with the {side} hand",
        ],
        [
            "^waves {poss} {side} hand back and forth {times}",
            "^signals with a wave of the {side} hand",
            "^waves at someone with the {side} hand",
        ],
    ),
    "raise_arms": (
        [
            "[both] ^raises both arms",
            "[one] ^raises the {side} arm",
            "[both,overhead] ^raises both arms above {poss} head",
            "[one,overhead] ^raises {poss} {side} arm overhead",
            "[forward] ^raises {arms} straight out in front",
            "[sideways] ^raises {arms} out to the {sides}",
            "^lifts {arms} up and ^lowers {pron} again",
            "[overhead] ^reaches {arms} up toward the sky",
            "^holds {arms} up for a moment",
            "[both,sideways] ^spreads {poss} arms out wide",
            "[long] ^holds {arms} up for about {secs}",
            "^puts {arms} up",
        ],
        [
            "[overhead] ^lifts {arms} high",
            "^elevates {arms} and then ^brings {pron} down",
            "^brings {arms} up",
        ],
    ),
    "clap": (
        [
            "^claps {poss} hands",
            "^claps {times}",
            "^claps {poss} hands {times}",
            "^claps {n} times",
            "^applauds",
            "^claps in front of {poss} chest",
            "^brings {poss} hands together {times}",
            "^gives {n} claps",
            "[many] ^claps repeatedly",
            "^claps {poss} hands together {n} times",
        ],
        [
            "^smacks {poss} palms together {times}",
            "^applauds by clapping {times}",
            "^does {n} hand claps",
        ],
    ),
    "bow": (
        [
            "^bows",
            "^bows down",
            "^takes a bow",
            "^bows forward about {deg} degrees",
            "[deep] ^bows deeply",
            "[slight] ^gives a slight bow",
            "^bends forward at the waist and ^straightens up",
            "^bows politely",
            "^leans forward in a bow",
            "^bows {poss} head and upper body",
            "[deep] ^does a deep bow",
        ],
        [
            "^inclines {poss} upper body forward about {deg} degrees",
            "^makes a respectful bow",
            "[slight] ^nods with a small bow",
        ],
    ),
    "reach_forward": (
        [
            "[one] ^reaches forward with the {side} hand",
            "[both] ^reaches forward with both hands",
            "^reaches out in front",
            "^stretches {arms} forward",
            "[up] ^reaches up and forward with {arms}",
            "[down] ^reaches forward and down with {arms}",
            "^extends {arms} forward",
            "[one] ^reaches for something in front with the {side} hand",
            "^reaches out with {arms}",
            "[level] ^reaches straight ahead at shoulder height",
            "^leans in and ^reaches forward",
        ],
        [
            "^extends {arms} to grab something ahead",
            "^stretches out to reach forward",
            "[one] ^reaches ahead using the {side} hand",
        ],
    ),
    "lunge": (
        [
            "^lunges forward with the {side} leg",
            "[one] ^does a lunge",
            "[many] ^does {n} lunges with the {side} leg",
            "^steps forward into a lunge",
            "^lunges forward {times}",
            "[one] ^does a lunge with the {side} leg",
            "[hips] ^lunges with {poss} hands on {poss} hips",
            "^steps forward with the {side} foot and ^lowers {poss} body",
            "^performs a forward lunge {times}",
            "^lunges {times} on the {side} leg",
        ],
        [
            "^drops into a lunge {times}",
            "^takes a lunging step with the {side} foot",
            "[many] ^completes {n} lunges leading with the {side} leg",
        ],
    ),
    "side_bend": (
        [
            "[one] ^bends to the {side}",
            "[one] ^leans to the {side}",
            "[both] ^bends to the left and to the right",
            "^stretches {poss} side",
            "[one] ^does a side bend to the {side}",
            "[both] ^leans side to side",
            "[arm_over] ^reaches an arm over {poss} head and ^leans to the side",
            "^bends sideways at the waist",
            "[one] ^tilts {poss} torso to the {side}",
            "^does a standing side stretch",
            "[one] ^bends to the {side} {times}",
        ],
        [
            "[one] ^leans over toward the {side}",
            "^stretches sideways",
            "[both] ^sways {poss} upper body left and right",
        ],
    ),
    "march_in_place": (
        [
            "^marches in place",
            "^marches on the spot",
            "^marches in place for {n} steps",
            "^marches {n} steps in place",
            "[high] ^does high knees",
            "[high] ^marches with high knees",
            "^lifts {poss} knees alternately",
            "^steps in place",
            "^marches without moving forward",
            "^raises {poss} knees in turn {n} times",
            "^stomps in place {n} times",
        ],
        [
            "^treads in place {n} steps",
            "^marks time in place",
            "[high] ^lifts {poss} knees high in place",
        ],
    ),
    "dance_step": (
        [
            "^dances",
            "^does a dance step",
            "^dances side to side",
            "^does a step-touch dance",
            "^steps side to side to the beat",
            "^does {n} side-to-side dance steps",
            "^grooves side to side",
            "[fast] ^dances quickly side to side",
            "^sways and ^steps to the music",
            "^dances in place, stepping left and right",
            "^bounces side to side, dancing",
        ],
        [
            "^performs a simple dance routine",
            "^dances to the rhythm, stepping side to side",
            "^busts a move",
        ],
    ),
    "stand_idle": (
        [
            "^stands still",
            "^stands in place",
            "^stands idle",
            "^stands for about {secs}",
            "^waits",
            "^stands and ^waits",
            "[shift] ^shifts {poss} weight to one side",
            "[look] ^looks around",
            "[look] ^stands and ^looks around",
            "^stays in place",
            "^remains standing",
            "[still] ^stands motionless",
        ],
        [
            "^idles in place",
            "^stands there for about {secs}",
            "^stays put",
        ],
    ),
}

SUBJECTS: tuple[tuple[str, str], ...] = (
    ("a person", "their"),
    ("someone", "their"),
    ("the person", "their"),
    ("a man", "his"),
    ("a woman", "her"),
    ("a human", "their"),
    ("the figure", "its"),
)
IMPERATIVE_P = 0.2
JOIN2 = (
    "{a}, then {b}",
    "{a} and then {b}",
    "{a}, and then {b}",
    "first {a}, then {b}",
    "{a} then {b}",
)
JOIN3 = (
    "{a}, then {b}, and then {c}",
    "{a}, {b}, and finally {c}",
    "first {a}, then {b}, and finally {c}",
    "{a}, then {b}, then {c}",
)
NUMBER_WORDS = (
    "zero one two three four five six seven eight nine ten eleven twelve thirteen fourteen "
    "fifteen sixteen seventeen eighteen nineteen twenty"
).split()
_IRREGULAR = {"does": "do", "goes": "go", "tiptoes": "tiptoe", "has": "have"}


@dataclasses.dataclass(frozen=True)
class Template:
    id: str  # "family/index"
    text: str
    needs: frozenset[str]
    forbids: frozenset[str]

    def fits(self, flags: set[str]) -> bool:
        return self.needs <= flags and not (self.forbids & flags)


def _parse(family: str, index: int, raw: str) -> Template:
    needs, forbids = set(), set()
    m = re.match(r"\[([^\]]*)\]\s*", raw)
    if m:
        for f in m.group(1).split(","):
            f = f.strip()
            (forbids.add(f[1:]) if f.startswith("!") else needs.add(f))
        raw = raw[m.end() :]
    return Template(f"{family}/{index}", raw, frozenset(needs), frozenset(forbids))


TRAIN: dict[str, tuple[Template, ...]] = {}
RESERVED: dict[str, tuple[Template, ...]] = {}
for _fam, (_train, _res) in _TEMPLATES.items():
    TRAIN[_fam] = tuple(_parse(_fam, i, s) for i, s in enumerate(_train))
    RESERVED[_fam] = tuple(_parse(_fam, len(_train) + i, s) for i, s in enumerate(_res))
# Template ids reserved for split_phrasing == "test" clips, per family.
RESERVED_TEMPLATES: dict[str, frozenset[str]] = {
    f: frozenset(t.id for t in ts) for f, ts in RESERVED.items()
}


# --------------------------------------------------------------------------------------------
# Fields from parameters


def _count(n: int) -> dict[str, Any]:
    return {"n": int(n)}


def _about(x: float, step: float) -> str:
    v = max(step, round(x / step) * step)
    return f"{v:g}"


def _unit(x: float, step: float, unit: str) -> str:
    """'2.5 meters', '1 meter' (x rounded to a multiple of step)."""
    v = _about(x, step)
    return f"{v} {unit}" if v == "1" else f"{v} {unit}s"


def caption_fields(family: str, p: Params, end: Sequence[float]) -> tuple[dict[str, Any], set[str]]:
    """Fields for the templates of ``family`` and its flags, from its params and the segment's
    end placement (dx, dy, dyaw) (travelled distance, turned angle)."""
    dist = math.hypot(end[0], end[1])
    f: dict[str, Any] = {}
    flags: set[str] = set()
    if family == "walk":
        v = p["speed"]
        flags.add("slow" if v < 1.0 else "fast" if v > 1.35 else "normal")
        f = {**_count(p["steps"]), "dist": _unit(dist, 0.5, "meter")}
    elif family == "run":
        v = p["speed"]
        flags |= {"jog"} if v < 2.6 else {"fast"} if v > 3.3 else set()
        f = {**_count(p["steps"]), "dist": _unit(dist, 0.5, "meter")}
    elif family == "walk_backward":
        flags |= {"slow"} if p["speed"] < 0.6 else set()
        flags |= {"look"} if p["look_back"] else set()
        f = {**_count(p["steps"]), "dist": _unit(dist, 0.5, "meter")}
    elif family == "crouch_walk":
        f = _count(p["steps"])
    elif family == "side_step":
        f = {**_count(p["count"]), "dir": p["direction"]}
    elif family == "turn":
        a = p["angle_deg"]
        flags |= {"around"} if a >= 160 else set()
        flags |= {"quarter"} if 80 <= a <= 100 else set()
        flags |= {"small"} if a < 60 else set()
        f = {"dir": p["direction"], "deg": _about(a, 5.0)}
    elif family == "spin":
        flags.add("one" if p["turns"] == 1 else "two")
        f = {**_count(p["turns"]), "dir": p["direction"]}
    elif family == "jump_in_place":
        flags.add("one" if p["reps"] == 1 else "many")
        flags |= {"high"} if p["height"] > 0.25 else set()
        f = _count(p["reps"])
    elif family == "jump_forward":
        d = p["distance"]
        flags |= {"far"} if d > 0.9 else {"short"} if d < 0.5 else set()
        f = {"dist": _unit(d, 0.1, "meter") if d < 1.0 else _unit(d, 0.5, "meter")}
    elif family == "jumping_jacks":
        f = _count(p["reps"])
    elif family == "squat":
        flags.add("one" if p["reps"] == 1 else "many")
        flags |= {"deep"} if p["depth"] > 0.45 else set()
        flags |= {"arms_forward"} if p["arms"] == "forward" else set()
        flags |= {"hips"} if p["arms"] == "hips" else set()
        f = _count(p["reps"])
    elif family == "kick":
        flags.add("one" if p["count"] == 1 else "many")
        flags |= {"high"} if p["height_deg"] > 65 else set()
        f = {**_count(p["count"]), "side": p["side"]}
    elif family == "punch":
        flags.add("one" if p["count"] == 1 else "many")
        flags |= {"alt"} if p["side"] == "alternate" else set()
        f = {**_count(p["count"]), "side": p["side"]}
    elif family == "wave":
        f = {**_count(p["count"]), "side": p["side"]}
    elif family == "raise_arms":
        both = p["which"] == "both"
        flags |= {"both" if both else "one", p["pose"]}
        flags |= {"long"} if p["hold"] > 2.0 else set()
        f = {
            "side": "" if both else p["which"],
            "arms": "both arms" if both else f"the {p['which']} arm",
            "pron": "them" if both else "it",
            "sides": "sides" if both else "side",
            "secs": _unit(p["hold"], 1.0, "second"),
        }
    elif family == "clap":
        flags |= {"many"} if p["count"] > 3 else set()
        f = _count(p["count"])
    elif family == "bow":
        a = p["angle_deg"]
        flags |= {"deep"} if a > 45 else {"slight"} if a < 30 else set()
        f = {"deg": _about(a, 5.0)}
    elif family == "reach_forward":
        both = p["which"] == "both"
        e = p["elevation_deg"]
        flags |= {"both" if both else "one"}
        flags |= {"up"} if e > 20 else {"down"} if e < -10 else {"level"}
        f = {
            "side": "" if both else p["which"],
            "arms": "both arms" if both else f"the {p['which']} arm",
        }
    elif family == "lunge":
        flags.add("one" if p["reps"] == 1 else "many")
        flags |= {"hips"} if p["hands_on_hips"] else set()
        f = {**_count(p["reps"]), "side": p["side"]}
    elif family == "side_bend":
        both = p["side"] == "both"
        flags |= {"both" if both else "one"}
        flags |= {"arm_over"} if p["arm_over"] else set()
        f = {**_count(p["reps"]), "side": "" if both else p["side"]}
    elif family == "march_in_place":
        flags |= {"high"} if p["knee_deg"] > 65 else set()
        f = _count(p["steps"])
    elif family == "dance_step":
        flags |= {"fast"} if p["bpm"] > 118 else set()
        f = _count(p["moves"])
    elif family == "stand_idle":
        flags.add({"still": "still", "shift_weight": "shift", "look_around": "look"}[p["variant"]])
        f = {"secs": _unit(p["duration"], 1.0, "second")}
    else:
        raise ValueError(f"no caption fields for family {family!r}")
    return f, flags


# --------------------------------------------------------------------------------------------
# Rendering


def _number(n: int, words: bool) -> str:
    return NUMBER_WORDS[n] if words and 0 <= n < len(NUMBER_WORDS) else str(n)


def _times(n: int, words: bool) -> str:
    if n == 1:
        return "once"
    if n == 2 and words:
        return "twice"
    return f"{_number(n, words)} times"


def _imperative(verb: str) -> str:
    """'walks' -> 'walk', 'reaches' -> 'reach', 'carries' -> 'carry' (our verbs only)."""
    if verb in _IRREGULAR:
        return _IRREGULAR[verb]
    if verb.endswith("ies"):
        return verb[:-3] + "y"
    if re.search(r"(ss|sh|ch|x|z)es$", verb):
        return verb[:-2]
    return verb[:-1] if verb.endswith("s") else verb


def render(
    tpl: Template, fields: dict[str, Any], *, words: bool, poss: str, imperative: bool
) -> str:
    """One verb phrase from a template."""
    vals = dict(fields)
    if "n" in vals:
        n = int(vals["n"])
        vals["n"], vals["times"] = _number(n, words), _times(n, words)
    vals["poss"] = poss
    text = tpl.text.format(**vals)
    if imperative:
        text = re.sub(r"\^([\w-]+)", lambda m: _imperative(m.group(1)), text)
    return re.sub(r"\s+", " ", text.replace("^", "")).strip()


def make_captions(
    rng: np.random.Generator,
    segments: Sequence[tuple[str, Params, Sequence[float]]],
    count: int,
    reserved: bool,
) -> tuple[list[str], list[list[str]]]:
    """Up to ``count`` different captions for a clip of (family, params, end) segments.

    reserved: use only the reserved templates (phrasing-test clips) instead of only the train
    ones. Returns the captions and, for each, the template id used for each segment.
    """
    pool = RESERVED if reserved else TRAIN
    info = [(fam, *caption_fields(fam, p, end)) for fam, p, end in segments]
    captions: list[str] = []
    ids: list[list[str]] = []
    for _ in range(4 * count):
        if len(captions) == count:
            break
        words = bool(rng.random() < 0.5)
        imperative = bool(rng.random() < IMPERATIVE_P)
        subject, poss = SUBJECTS[int(rng.integers(len(SUBJECTS)))]
        if imperative:
            poss = "your"
        vps, used = [], []
        for fam, fields, flags in info:
            cands = [t for t in pool[fam] if t.fits(flags)]
            tpl = cands[int(rng.integers(len(cands)))]
            vps.append(render(tpl, fields, words=words, poss=poss, imperative=imperative))
            used.append(tpl.id)
        if len(vps) == 1:
            body = vps[0]
        elif len(vps) == 2:
            body = JOIN2[int(rng.integers(len(JOIN2)))].format(a=vps[0], b=vps[1])
        else:
            body = JOIN3[int(rng.integers(len(JOIN3)))].format(a=vps[0], b=vps[1], c=vps[2])
        text = body if imperative else f"{subject} {body}"
        if imperative and body.startswith("first "):
            text = body
        text = text + "."
        if rng.random() < 0.3:
            text = text[0].upper() + text[1:]
        if text not in captions:
            captions.append(text)
            ids.append(used)
    return captions, ids
