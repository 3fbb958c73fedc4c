"""The instruction parser (resem3d.reasoner.instructions): instructions as people word them.

Each task's rewordings must give the same intent and arguments as the task's own instruction
and, through the templates, the very same program. Instructions the parser cannot understand
fail at once, naming the words it did not understand.
"""

from dataclasses import asdict

import pytest

from resem3d.reasoner.instructions import PlanningError, gerund, parse
from resem3d.reasoner.templates import TEMPLATES, build
from resem3d.reasoner.vocabulary import OBJECTS

DEFAULTS = {   # the task suite's instructions (services/simulator/tasks; pinned in test_planner_golden.py)
    "mug_to_plate": "Pick up the mug by its handle and put it on the plate.",
    "open_drawer": "Open the drawer.",
    "pen_into_holder": "Put the pen into the pen holder.",
    "press_toaster_lever": "Push the toaster lever down.",
    "pour_beaker_into_flask": "Pour the liquid from the beaker into the flask.",
    "tube_into_rack": "Put the test tube into the rack.",
    "stir_beaker": "Stir the solution in the beaker with the glass rod.",
    "grind_in_mortar": "Grind in the mortar with the pestle.",
    "flask_onto_stirrer": "Pick up the Erlenmeyer flask and place it on the magnetic stirrer.",
    "dropper_over_tube": "Hold the dropper's tip just above the test tube's opening.",
}

REWORDED = {
    "mug_to_plate": [
        "Pick the cup up by its handle and put it down on the dish.",          # split phrasal verbs, synonyms
        "Place the coffee mug onto the plate.",                                # place ... onto
        "Mug onto the plate, please.",                                         # X onto Y, no verb
        "Grab the teacup by the handle and set it down on top of the saucer.",
        "Could you carefully move the mug from the table onto the plate?",
        "Lift the cup up and lay it down on the dinner plate.",
        "Taking the mug by its handle, put it on the plate.",                 # -ing form
        "I'd like the mug on the plate.",
    ],
    "open_drawer": [
        "Take out the drawer.",                                               # take out
        "Take the drawer out.",                                               # split
        "Pull the drawer out, please.",
        "Could you pull open the kitchen drawer?",
        "Open up the cabinet.",
        "Pull the drawer by its handle.",
        "Slide the desk drawer open.",
    ],
    "pen_into_holder": [
        "Pen into the pen holder.",                                           # X into Y
        "Insert the ballpoint into the pencil holder.",
        "Stand the pen upright in the pen cup.",
        "Drop the marker into the pen pot.",
        "Slot the pen into the holder, then let go.",
        "Place the biro inside the desk organiser.",
    ],
    "press_toaster_lever": [
        "Push down the lever of the toaster.",                                # push down
        "Push the toaster's lever down.",
        "Press down on the toaster lever.",
        "Turn the toaster on.",                                               # split, particle at the end
        "Switch on the toaster.",
        "Lower the lever on the toaster.",
        "Start the toaster.",
        "Pull the toaster's handle down.",
    ],
    "pour_beaker_into_flask": [
        "Pour the beaker into the flask.",
        "Empty the beaker into the round flask.",
        "Pour out the solution from the beaker into the flask.",
        "Fill the flask from the beaker.",                                    # fill: the object is the destination
        "Fill up the flask with the contents of the beaker.",
        "Tip out the liquid from the beaker into the round bottom flask.",
        "Decant the beaker's contents into the flask.",
        "Empty the liquid in the beaker into the flask.",                     # the last destination
        "Transfer the beaker's solution into the flask.",                     # a liquid moved: a pour
        "Put the beaker's contents into the flask.",
    ],
    "tube_into_rack": [
        "Test tube into the rack.",
        "Insert the vial into the test tube rack.",
        "Slot the tube in the tube stand.",
        "Lower the test tube into the rack.",
        "Put the test tube in to the rack.",
        "Pick up the tube and stand it in the rack.",
        "Insert the tube into a slot of the rack.",                           # "a slot": a noun here
    ],
    "stir_beaker": [
        "Use the glass rod to stir the solution in the beaker.",              # use X to ...
        "Using the stirring rod, mix up the contents of the beaker.",
        "Mix the solution in the beaker by stirring it with the rod.",
        "Stir up the beaker with the glass stirrer.",
        "Swirl the glass rod around in the beaker.",
        "Agitate the beaker's contents using the stir rod.",
        "Stir the beaker's contents in circles with the rod.",
    ],
    "grind_in_mortar": [
        "Use the pestle to grind the sample in the mortar.",                  # use X to ...
        "Grind up the powder in the mortar with the pestle.",
        "Crush the salt in the mortar bowl using the pestle.",
        "Get the pestle and pound the sample in the mortar.",
        "Pulverise the grains in the mortar.",
        "With the pestle, mash the spices in the grinding bowl.",
    ],
    "flask_onto_stirrer": [
        "Put the conical flask onto the stir plate.",
        "Place the Erlenmeyer flask on top of the magnetic stirrer.",
        "Erlenmeyer flask onto the hot plate.",
        "Pick the erlenmeyer up and set it down on the stirrer.",
        "Move the conical flask by its neck onto the magnetic stirring plate.",
        "Carefully lift the titration flask and put it on the hotplate.",
    ],
    "dropper_over_tube": [
        "Use the dropper to hold its tip just above the test tube.",          # use X to ...
        "Using the pipette, hover its tip over the tube.",
        "Hold the pipette right above the vial.",
        "Keep the eyedropper's tip just over the test tube's opening.",
        "Position the dropper's tip above the opening of the test tube.",
        "Bring the pasteur pipette over the test tube and hold it there.",
    ],
}

NOT_UNDERSTOOD = [
    ("Sing a song.", r"does not know the words 'sing', 'song'"),
    ("Dance with the mug.", r"does not know the word 'dance'"),
    ("Put the mug next to the plate.", r"does not know the word 'next'"),
    ("Put the mug under the plate.", r"does not know the word 'under'"),
    ("Stir the beaker three times with the rod.", r"does not know the words 'three', 'times'"),
    ("Don't pour the beaker into the flask.", r"does not know the words 'don', 't'"),
    ("Put the mug on the chair.", r"does not know the word 'chair'"),
    ("Put the pen.", r"where should the pen go\? \(no destination"),
    ("Put the pen in the stand.", r"does not know the word 'stand'"),
    ("Open the beaker.", r"cannot understand 'Open the beaker.': found objects \['beaker'\]"),
    ("Pour the beaker.", r"pour: no destination container"),
    ("Stir the beaker with the rod and pour it into the flask.", r"more than one task \(pour, stir\)"),
    ("Open the drawer and put the pen in it.", r"to open the drawer the planner needs no pen"),
    ("Press the toaster lever with the pen.", r"to press the toaster the planner needs no pen"),
    ("", r"the instruction is empty"),
]


def args(text):
    """(intent, object, destination, grasp part, target part), parts as the templates resolve them."""
    i = parse(text)
    info = OBJECTS[i.obj]
    if i.kind == "press":
        target = i.target_part or info.parts["lever"]
    elif i.dst:
        d = OBJECTS[i.dst]
        target = i.target_part or ((d.support or d.opening) if i.kind == "place" else d.opening)
    else:
        target = None
    return (i.kind, i.obj, i.dst, i.grasp or info.grasp, target)


def program(text):
    d = build(text).to_dict()
    d.pop("instruction")
    return d


@pytest.mark.parametrize("task,text", [(t, x) for t, xs in REWORDED.items() for x in xs])
def test_reworded_instructions_give_the_tasks_intent_arguments_and_program(task, text):
    assert args(text) == args(DEFAULTS[task])
    assert program(text) == program(DEFAULTS[task])


@pytest.mark.parametrize("text,message", NOT_UNDERSTOOD)
def test_instructions_not_understood_fail_naming_the_words(text, message):
    with pytest.raises(PlanningError, match=message):
        parse(text)


def test_every_intent_has_one_registered_template_and_every_task_uses_one():
    assert sorted(TEMPLATES) == ["grind", "hold", "insert", "open", "pick", "place", "pour", "press", "stir"]
    assert {parse(t).kind for t in DEFAULTS.values()} <= set(TEMPLATES)
    assert parse("Pick up the cup.").kind == "pick" and parse("Take the pen out of the holder.").obj == "pen"


def test_gerunds():
    assert [gerund(v) for v in ("pour", "place", "put", "stir", "mix", "take", "open")] == \
        ["pouring", "placing", "putting", "stirring", "mixing", "taking", "opening"]
    # "opening" stays the part word: the dropper task's own instruction ends with it
    assert asdict(parse(DEFAULTS["dropper_over_tube"]))["kind"] == "hold"


def test_random_word_salad_either_parses_or_fails_with_a_planning_error():
    """Sentences drawn from the planner's own vocabulary and a few foreign words: parse never
    fails in any other way, and every failure names what it did not understand."""
    import random

    from resem3d.reasoner.vocabulary import FILLERS, PREPOSITIONS, VERBS

    vocab = ([p for ps in VERBS.values() for p in ps] + list(PREPOSITIONS) + sorted(FILLERS)
             + [s for o in OBJECTS.values() for s in o.synonyms] + ["zebra", "42", "é", "'s", "-", "..."])
    rng = random.Random(0)
    parsed = 0
    for _ in range(400):
        text = " ".join(rng.choice(vocab) for _ in range(rng.randint(1, 12)))
        try:
            intent = parse(text)
        except PlanningError as exc:
            assert "cannot understand" in str(exc) or "no destination" in str(exc) or "empty" in str(exc), text
            continue
        parsed += 1
        assert intent.kind in TEMPLATES and intent.obj in OBJECTS and (not intent.dst or intent.dst in OBJECTS)
        build(text)                     # and every parsed intent builds
    assert parsed > 20


def test_the_template_backend_refuses_at_the_first_module_naming_the_words():
    from resem3d.reasoner.mllm.base import MLLMError, Request
    from resem3d.reasoner.modules import TaskModules
    from resem3d.reasoner.planner import TemplateBackend

    with pytest.raises(Exception, match=r"does not know the word 'beside'"):
        TaskModules(TemplateBackend()).plan("Put the mug beside the plate.")
    with pytest.raises(MLLMError, match="template planner: cannot understand"):
        TemplateBackend().ask(Request(kind="task_planner", prompt="", schema={},
                                      inputs={"instruction": "Put the mug beside the plate."}))
