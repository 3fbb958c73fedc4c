"""Object nouns, their parts and the refinement each part needs, and the verbs,
phrasal verbs, prepositions and filler words the offline planner's parser
(`resem3d.reasoner.instructions`) understands; a word in none of them fails the
instruction.

Names here are the reasoner's; `canonical()` maps synonyms (and the
simulator's names, where they differ, via `NAME_ALIASES`) onto them. A part
``""`` means the whole object. Constraint ids are ``"<object>/<name>"`` with
name = region (whole object), ``part_region`` (both), part, or ``body``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from resem3d.reasoner.interfaces import RefineMode


@dataclass(frozen=True)
class PartRef:
    part: str = ""                 # "" = the whole object
    region: str = ""               # sub-region for geometric refinement / name for positional
    mode: RefineMode = "none"

    def name(self) -> str:
        if self.part and self.region and self.region != self.part:
            return f"{self.part}_{self.region}"
        return self.region or self.part or "body"

    def describe(self, obj: str) -> str:
        noun = obj.replace("_", " ")
        what = self.region or self.part
        if not what:
            return f"the {noun}"
        if self.part and self.region and self.region != self.part:
            return f"the {self.region} of the {self.part} of the {noun}"
        return f"the {what.replace('_', ' ')} of the {noun}"


def constraint_id(obj: str, ref: PartRef) -> str:
    return f"{obj}/{ref.name()}"


@dataclass(frozen=True)
class ObjectInfo:
    synonyms: tuple[str, ...]
    category: str                              # household / chemical
    grasp: PartRef = PartRef()                 # where to hold it
    parts: dict[str, PartRef] = field(default_factory=dict)   # named parts a phrase can ask for
    opening: PartRef | None = None             # what to put things into / pour into / hold over
    support: PartRef | None = None             # what to put things on
    tool_end: PartRef | None = None            # a tool's working end (pen end, rod end, pestle head, dropper tip)
    upright: bool = True                       # keep it upright while carrying


OBJECTS: dict[str, ObjectInfo] = {
    "mug": ObjectInfo(("mug", "cup", "coffee mug", "coffee cup", "tea cup", "teacup", "tea mug", "beaker mug"), "household",
                      grasp=PartRef("handle", "handle", "geometric"),
                      parts={"handle": PartRef("handle", "handle", "geometric"),
                             "rim": PartRef("", "opening", "positional"),
                             "opening": PartRef("", "opening", "positional")}),
    "plate": ObjectInfo(("plate", "dish", "saucer", "platter", "dinner plate", "side plate", "serving plate"), "household",
                        support=PartRef()),
    "drawer": ObjectInfo(("drawer", "cabinet drawer", "desk drawer", "kitchen drawer", "cupboard drawer",
                          "dresser drawer", "cabinet"), "household",
                         grasp=PartRef("handle", "handle", "geometric"),
                         parts={"handle": PartRef("handle", "handle", "geometric"),
                                "knob": PartRef("handle", "handle", "geometric")}),
    "pen": ObjectInfo(("pen", "ballpoint pen", "ballpoint", "marker", "felt pen", "biro", "ink pen",
                      "felt tip pen", "pencil"), "household",
                      grasp=PartRef(), tool_end=PartRef("", "end", "geometric"), upright=False,
                      parts={"end": PartRef("", "end", "geometric"), "tip": PartRef("", "end", "geometric")}),
    "pen_holder": ObjectInfo(("pen holder", "pencil holder", "pen cup", "pen pot", "pencil cup",
                              "desk organizer", "desk organiser", "holder", "pen jar", "pencil jar", "pen stand",
                              "pencil pot"), "household",
                             opening=PartRef("", "opening", "positional")),
    "toaster": ObjectInfo(("toaster", "bread toaster", "pop up toaster"), "household",
                          parts={"lever": PartRef("lever", "top", "geometric"),
                                 "handle": PartRef("lever", "top", "geometric"),
                                 "button": PartRef("lever", "top", "geometric"),
                                 "switch": PartRef("lever", "top", "geometric"),
                                 "slider": PartRef("lever", "top", "geometric"),
                                 "plunger": PartRef("lever", "top", "geometric")}),
    "beaker": ObjectInfo(("beaker", "glass beaker", "measuring beaker", "lab beaker", "griffin beaker"), "chemical", grasp=PartRef(),
                         opening=PartRef("", "opening", "positional")),
    "flask": ObjectInfo(("flask", "round flask", "volumetric flask", "round bottom flask",
                         "round-bottom flask", "round bottomed flask", "florence flask", "boiling flask"), "chemical",
                        grasp=PartRef("neck", "", "positional"), opening=PartRef("", "opening", "positional")),
    "erlenmeyer_flask": ObjectInfo(("erlenmeyer flask", "erlenmeyer", "conical flask", "titration flask", "cone flask",
                                    "erlenmeyer beaker"),
                                   "chemical", grasp=PartRef("neck", "", "positional"),
                                   parts={"neck": PartRef("neck", "", "positional")},
                                   opening=PartRef("", "opening", "positional")),
    "magnetic_stirrer": ObjectInfo(("magnetic stirrer", "stirrer", "stir plate", "stirring plate",
                                    "magnetic stir plate", "hot plate", "hotplate", "magnetic mixer",
                                    "magnetic stirring plate", "stirring hotplate", "heater stirrer", "mixer plate"),
                                   "chemical", support=PartRef("top_plate", "", "none")),
    # inserted bottom first: its closed end is the working end that goes down into a rack's hole
    "test_tube": ObjectInfo(("test tube", "tube", "vial", "testtube", "sample tube", "culture tube", "glass tube"), "chemical", grasp=PartRef(),
                            opening=PartRef("", "opening", "positional"), upright=False,
                            tool_end=PartRef("", "bottom", "geometric"),
                            parts={"bottom": PartRef("", "bottom", "geometric")}),
    "rack": ObjectInfo(("rack", "test tube rack", "tube rack", "tube holder", "test tube holder",
                        "test tube stand", "tube stand", "tube support", "test tube support"), "chemical",
                       opening=PartRef("hole", "", "positional")),
    "glass_rod": ObjectInfo(("glass rod", "stirring rod", "stir rod", "rod", "glass stick",
                             "stirring stick", "glass stirrer", "glass stirring rod", "glass stir stick"), "chemical",
                            grasp=PartRef(), tool_end=PartRef("", "end", "geometric"), upright=False),
    "mortar": ObjectInfo(("mortar", "grinding bowl", "mortar bowl", "bowl", "stone bowl"), "chemical", opening=PartRef("", "bowl", "positional")),
    "pestle": ObjectInfo(("pestle", "grinder", "grinding stick", "masher", "crusher", "grinding tool",
                                   "pounder"), "chemical", grasp=PartRef("handle"),
                         tool_end=PartRef("", "head", "geometric"), upright=False,
                         parts={"head": PartRef("", "head", "geometric"), "handle": PartRef("handle")}),
    "dropper": ObjectInfo(("dropper", "pipette", "eyedropper", "eye dropper", "dropping pipette",
                           "pasteur pipette", "pipet", "transfer pipette", "medicine dropper", "dropper pipette"), "chemical", grasp=PartRef(),
                          tool_end=PartRef("", "tip", "geometric"), upright=False,
                          parts={"tip": PartRef("", "tip", "geometric")}),
}

# The simulator's (or a user's) other names for the reasoner's objects and parts.
NAME_ALIASES: dict[str, str] = {
    "cup": "mug", "erlenmeyer": "erlenmeyer_flask", "conical_flask": "erlenmeyer_flask",
    "stirrer": "magnetic_stirrer", "stir_plate": "magnetic_stirrer", "tube": "test_tube",
    "testtube": "test_tube", "test_tube_rack": "rack", "tube_rack": "rack", "rod": "glass_rod",
    "stirring_rod": "glass_rod", "pipette": "dropper", "pencil_holder": "pen_holder",
}


def canonical(name: str) -> str:
    key = name.strip().lower().replace(" ", "_").replace("-", "_")
    return NAME_ALIASES.get(key, key)


# Verb intents, each with its phrases (matched on word boundaries, longest first; a phrase's first
# word also matches in its -ing form: "pouring", "putting"). "fill" is the pour whose direct object
# is the destination ("fill the flask from the beaker").
VERBS: dict[str, tuple[str, ...]] = {
    "pour": ("pour", "empty", "decant", "transfer the liquid", "transfer the solution", "tip out",
             "tip the contents", "pour out", "empty out", "dump", "transfer the contents", "transfer the water"),
    "fill": ("fill", "fill up", "top up"),
    "stir": ("stir", "mix", "agitate", "swirl", "whisk", "stir up", "mix up", "blend", "churn"),
    "grind": ("grind", "crush", "pulverize", "pulverise", "pound", "mash", "powder", "mill", "grind up",
              "crush up", "smash", "triturate"),
    "open": ("open", "pull out", "pull open", "slide out", "draw out", "pull the drawer", "take out", "open up",
             "slide open", "draw open", "pull", "yank", "unclose"),
    "press": ("press", "push down", "push", "depress", "lower the lever", "pull down", "switch on",
              "turn on", "start the toaster", "activate", "press down", "push down on", "flip down", "toast",
              "engage", "hit", "start toasting", "trigger", "start"),
    "hold": ("hold", "position", "hover", "keep", "bring", "place the tip", "put the tip", "move the tip",
             "suspend", "align", "hold up"),
    "insert": ("insert", "slide", "stick", "slot", "plug", "dip", "stand", "drop", "put in", "slide in", "sink",
               "poke", "push in", "fit"),
    "place": ("put", "place", "set", "lay", "rest", "deposit", "move", "transfer", "carry", "bring",
              "return", "stand", "put down", "set down", "lay down", "place down", "lower", "relocate", "shift",
              "leave", "park", "settle", "drop off", "stack", "load", "mount", "sit"),
    "pick": ("pick up", "pick", "grab", "grasp", "take", "lift", "get", "seize", "fetch", "collect", "lift up",
             "raise", "pluck", "retrieve", "snatch", "hoist", "remove", "take hold of", "grip"),
}

# Phrasal verbs whose particle may come after the object ("pick the mug up", "push the lever
# down", "take the drawer out"): (verb, particle) -> intent, the particle at most 5 words on.
SPLIT_VERBS: dict[tuple[str, str], str] = {
    ("pick", "up"): "pick", ("lift", "up"): "pick", ("put", "down"): "place", ("set", "down"): "place",
    ("lay", "down"): "place", ("place", "down"): "place", ("push", "down"): "press", ("press", "down"): "press",
    ("pull", "down"): "press", ("flip", "down"): "press", ("turn", "on"): "press", ("switch", "on"): "press",
    ("take", "out"): "open", ("pull", "out"): "open", ("slide", "out"): "open", ("draw", "out"): "open",
    ("pull", "open"): "open", ("slide", "open"): "open", ("stir", "up"): "stir", ("mix", "up"): "stir",
    ("grind", "up"): "grind", ("crush", "up"): "grind", ("pour", "out"): "pour", ("fill", "up"): "fill",
}

# Words that carry no meaning the planner needs (articles, pronouns, politeness, manner, the
# robot itself, the material in a container, sequence words, particles). Any other word that
# is not an object, part, verb or preposition is not understood and the instruction fails.
FILLERS: frozenset[str] = frozenset("""
a an the this that these those it its they them their his her my your our some any each every all both
one other another s please kindly could can would will you i we me us let lets do does should must shall
may might need want like wish try make sure go ahead now then and after afterwards afterward first firstly
second finally also too once is are be being been was were get gently carefully slowly quickly softly
firmly steadily smoothly thoroughly completely fully well properly securely safely straight straightly directly
exactly precisely just right upright vertically horizontally still again back away up down out off around
round about here there so as while whilst until when robot arm gripper hand finger fingers claw effector
content contents liquid solution water sample powder substance chemical mixture reagent salt sugar grain seed
bean spice bread slice toast coffee tea milk juice little bit bit slightly side top bottom center centre
middle edge surface body part table tabletop desk counter workspace bench scene for way thing item object
entire whole keeping holding making using end tip head neck handle lever knob button rim mouth of with to
opening hole lip front ok okay hey thanks thank d ll m re ve circle circular motion slot
""".split())

PREPOSITIONS: dict[str, str] = {
    "into": "in", "in": "in", "inside": "in", "inside of": "in", "within": "in", "down into": "in",
    "on": "on", "onto": "on", "on top of": "on", "upon": "on", "atop": "on",
    "above": "over", "over": "over", "just above": "over", "right above": "over", "just over": "over",
    "on top": "on",
    "with": "with", "using": "with", "by means of": "with",
    "from": "from", "out of": "from",
    "by": "by", "at": "by", "by its": "by", "at its": "by",
    "to": "to", "toward": "to", "towards": "to",
    "use": "with", "utilize": "with", "utilise": "with", "off": "from", "off of": "from", "away from": "from",
    "onto the top of": "on", "down onto": "on", "down on": "on", "in to": "in", "on to": "on",
}

_WORD = re.compile(r"[a-z0-9]+")


def tokens(text: str) -> list[str]:
    return _WORD.findall(text.lower().replace("-", " "))


def singular(word: str) -> str:
    if len(word) > 3 and word.endswith("es") and word[:-2].endswith(("sh", "ch", "x", "ss")):
        return word[:-2]
    if len(word) > 3 and word.endswith("s") and not word.endswith("ss"):
        return word[:-1]
    return word
