"""The template planner's programs for the task suite's default instructions are pinned.

`data/planner_programs.json` holds, for each of the ten tasks' instructions (read here from the
simulator's task registry, so a changed instruction is noticed), the whole plan the templates
build: intent and its arguments, constraints, and every subtask's pre/post-condition, cost and
execution code with the default `TemplateParams`. It was written at commit 6e9cf6c, before the
planner was split into parser / templates / motions, and is what the split must reproduce.
A deliberate change of a program regenerates it with
``python tests/reasoner/test_planner_golden.py --write`` (and says so in the commit).
"""

import json
import sys
from dataclasses import asdict
from pathlib import Path

import pytest

from resem3d.reasoner.planner import build
from resem3d.simulator.tasks import TASKS, load_all

GOLDEN = Path(__file__).parent / "data" / "planner_programs.json"
SUITE = ["mug_to_plate", "open_drawer", "pen_into_holder", "press_toaster_lever", "pour_beaker_into_flask",
         "tube_into_rack", "stir_beaker", "grind_in_mortar", "flask_onto_stirrer", "dropper_over_tube"]


def program(text: str) -> dict:
    t = build(text)
    d = t.to_dict()
    i = t.intent
    d["intent_args"] = {"obj": i.obj, "dst": i.dst, "grasp": asdict(i.grasp) if i.grasp else None,
                        "target_part": asdict(i.target_part) if i.target_part else None,
                        "mentions": [asdict(m) for m in i.mentions]}
    return json.loads(json.dumps(d))


def defaults() -> dict[str, str]:
    load_all()
    return {name: TASKS[name].instruction for name in SUITE}


def test_the_suite_instructions_are_the_pinned_ones():
    assert defaults() == json.loads(GOLDEN.read_text())["defaults"]


@pytest.mark.parametrize("task", SUITE)
def test_programs_for_the_default_instructions_are_unchanged(task):
    golden = json.loads(GOLDEN.read_text())
    text = golden["defaults"][task]
    want, got = golden["programs"][text], program(text)
    assert got.keys() == want.keys()
    assert got["intent"] == want["intent"] and got["intent_args"] == want["intent_args"]
    assert got["constraints"] == want["constraints"]
    assert len(got["subtasks"]) == len(want["subtasks"])
    for k, (g, w) in enumerate(zip(got["subtasks"], want["subtasks"])):
        for f in w:
            assert g[f] == w[f], f"{task}: subtask {k} ({w['description']!r}) field {f} differs"


if __name__ == "__main__" and sys.argv[1:] == ["--write"]:
    texts = defaults()
    GOLDEN.write_text(json.dumps({"defaults": texts, "programs": {t: program(t) for t in texts.values()}},
                                 indent=1, sort_keys=True))
