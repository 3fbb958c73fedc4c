"""Object nouns, their parts and the refinement each part needs, and the verb
synonyms the offline planner understands.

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
    "mug": ObjectInfo(("mug", "cup", "coffee mug", "coffee cup", "tea cup", "teacup"), "household",
                      grasp=PartRef("handle", "handle", "geometric"),
                      parts={"handle": PartRef("handle", "handle", "geometric"),
                             "rim": PartRef("", "opening", "positional"),
                             "opening": PartRef("", "opening", "positional")}),
    "plate": ObjectInfo(("plate", "dish", "saucer", "platter", "dinner plate"), "household",
                        support=PartRef()),
    "drawer": ObjectInfo(("drawer", "cabinet drawer", "desk drawer"), "household",
                         grasp=PartRef("handle", "handle", "geometric"),
                         parts={"handle": PartRef("handle", "handle", "geometric"),
                                "knob": PartRef("handle", "handle", "geometric")}),
    "pen": ObjectInfo(("pen", "ballpoint pen", "ballpoint", "marker", "felt pen"), "household",
                      grasp=PartRef(), tool_end=PartRef("", "end", "geometric"), upright=False,
                      parts={"end": PartRef("", "end", "geometric"), "tip": PartRef("", "end", "geometric")}),
    "pen_holder": ObjectInfo(("pen holder", "pencil holder", "pen cup", "pen pot", "pencil cup",
                              "desk organizer", "holder"), "household",
                             opening=PartRef("", "opening", "positional")),
    "toaster": ObjectInfo(("toaster",), "household",
                          parts={"lever": PartRef("lever", "top", "geometric"),
                                 "handle": PartRef("lever", "top", "geometric"),
                                 "button": PartRef("lever", "top", "geometric")}),
    "beaker": ObjectInfo(("beaker", "glass beaker"), "chemical", grasp=PartRef(),
                         opening=PartRef("", "opening", "positional")),
    "flask": ObjectInfo(("flask", "round flask", "volumetric flask", "round bottom flask",
                         "round-bottom flask"), "chemical",
                        grasp=PartRef("neck", "", "positional"), opening=PartRef("", "opening", "positional")),
    "erlenmeyer_flask": ObjectInfo(("erlenmeyer flask", "erlenmeyer", "conical flask", "titration flask"),
                                   "chemical", grasp=PartRef("neck", "", "positional"),
                                   parts={"neck": PartRef("neck", "", "positional")},
                                   opening=PartRef("", "opening", "positional")),
    "magnetic_stirrer": ObjectInfo(("magnetic stirrer", "stirrer", "stir plate", "stirring plate",
                                    "magnetic stir plate", "hot plate", "hotplate", "magnetic mixer"),
                                   "chemical", support=PartRef("top_plate", "", "none")),
    # inserted bottom first: its closed end is the working end that goes down into a rack's hole
    "test_tube": ObjectInfo(("test tube", "tube", "vial", "testtube"), "chemical", grasp=PartRef(),
                            opening=PartRef("", "opening", "positional"), upright=False,
                            tool_end=PartRef("", "bottom", "geometric"),
                            parts={"bottom": PartRef("", "bottom", "geometric")}),
    "rack": ObjectInfo(("rack", "test tube rack", "tube rack", "tube holder", "test tube holder",
                        "test tube stand", "tube stand"), "chemical",
                       opening=PartRef("hole", "", "positional")),
    "glass_rod": ObjectInfo(("glass rod", "stirring rod", "stir rod", "rod", "glass stick",
                             "stirring stick", "glass stirrer"), "chemical",
                            grasp=PartRef(), tool_end=PartRef("", "end", "geometric"), upright=False),
    "mortar": ObjectInfo(("mortar", "grinding bowl"), "chemical", opening=PartRef("", "bowl", "positional")),
    "pestle": ObjectInfo(("pestle", "grinder", "grinding stick"), "chemical", grasp=PartRef("handle"),
                         tool_end=PartRef("", "head", "geometric"), upright=False,
                         parts={"head": PartRef("", "head", "geometric"), "handle": PartRef("handle")}),
    "dropper": ObjectInfo(("dropper", "pipette", "eyedropper", "eye dropper", "dropping pipette",
                           "pasteur pipette"), "chemical", grasp=PartRef(),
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


# Verb intents, each with its phrases (matched on word boundaries, longest first).
VERBS: dict[str, tuple[str, ...]] = {
    "pour": ("pour", "empty", "decant", "transfer the liquid", "transfer the solution", "tip out",
             "tip the contents"),
    "stir": ("stir", "mix", "agitate", "swirl", "whisk"),
    "grind": ("grind", "crush", "pulverize", "pulverise", "pound", "mash", "powder", "mill"),
    "open": ("open", "pull out", "pull open", "slide out", "draw out", "pull the drawer"),
    "press": ("press", "push down", "push", "depress", "lower the lever", "pull down", "switch on",
              "turn on", "start the toaster", "activate"),
    "hold": ("hold", "position", "hover", "keep", "bring", "place the tip", "put the tip", "move the tip"),
    "insert": ("insert", "slide", "stick", "slot", "plug", "dip", "stand", "drop"),
    "place": ("put", "place", "set", "lay", "rest", "deposit", "move", "transfer", "carry", "bring",
              "return", "stand"),
    "pick": ("pick up", "pick", "grab", "grasp", "take", "lift", "get", "seize", "fetch", "collect"),
}

PREPOSITIONS: dict[str, str] = {
    "into": "in", "in": "in", "inside": "in", "inside of": "in", "within": "in", "down into": "in",
    "on": "on", "onto": "on", "on top of": "on", "upon": "on", "atop": "on",
    "above": "over", "over": "over", "just above": "over", "right above": "over", "just over": "over",
    "on top": "on",
    "with": "with", "using": "with", "by means of": "with",
    "from": "from", "out of": "from",
    "by": "by", "at": "by", "by its": "by", "at its": "by",
    "to": "to", "toward": "to", "towards": "to", "next to": "to",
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
