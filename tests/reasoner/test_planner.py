"""The offline planner: the ten instructions, paraphrases, the seven modules' artefacts."""

import pytest

from resem3d.reasoner import sandbox
from resem3d.reasoner.mllm.base import MLLMError, Request
from resem3d.reasoner.modules import MODULES, ModuleError, TaskModules, load_prompt
from resem3d.reasoner.planner import PlanningError, TemplateBackend, build, parse
from resem3d.reasoner.primitives import api_names

# task -> (intent, moved object, destination, {constraint id: refinement mode} the task needs)
EXPECTED = {
    "mug_to_plate": ("place", "mug", "plate", {"mug/handle": "geometric"}),
    "open_drawer": ("open", "drawer", "", {"drawer/handle": "geometric"}),
    "pen_into_holder": ("insert", "pen", "pen_holder", {"pen/end": "geometric", "pen_holder/opening": "positional"}),
    "press_toaster_lever": ("press", "toaster", "", {"toaster/lever_top": "geometric"}),
    "pour_beaker_into_flask": ("pour", "beaker", "flask", {"flask/opening": "positional"}),
    "tube_into_rack": ("insert", "test_tube", "rack", {"rack/hole": "positional"}),
    "stir_beaker": ("stir", "glass_rod", "beaker", {"glass_rod/end": "geometric", "beaker/opening": "positional"}),
    "grind_in_mortar": ("grind", "pestle", "mortar", {"pestle/head": "geometric", "mortar/bowl": "positional"}),
    "flask_onto_stirrer": ("place", "erlenmeyer_flask", "magnetic_stirrer", {"erlenmeyer_flask/neck": "positional"}),
    "dropper_over_tube": ("hold", "dropper", "test_tube", {"dropper/tip": "geometric",
                                                           "test_tube/opening": "positional"}),
}

PARAPHRASES = {
    "mug_to_plate": ["Grab the cup by the handle and set it down on the dish.",
                     "Take the coffee mug by its handle, then place it onto the plate",
                     "Move the mug onto the plate, holding it by the handle.",
                     "put the MUG on the plate",
                     "Could you pick the mug up by the handle and put it down on the plate?",
                     "Using its handle, lift the mug and place it on the plate",
                     "Take the mugs to the plate by the handle"],
    "open_drawer": ["Pull the drawer open.", "Please open the cabinet drawer", "Slide out the drawer."],
    "pen_into_holder": ["Insert the pen into the pen holder.", "Place the pen in the pencil holder.",
                        "Stick the ballpoint pen inside the pen cup.", "Put the pen in the holder"],
    "press_toaster_lever": ["Press the toaster lever down.", "Push down the lever of the toaster.",
                            "Depress the toaster's lever.", "Lower the lever on the toaster"],
    "pour_beaker_into_flask": ["Pour the beaker's contents into the flask.", "Empty the beaker into the flask.",
                               "Decant the solution from the beaker into the round flask.",
                               "Transfer the liquid from the beaker to the flask"],
    "tube_into_rack": ["Insert the test tube into the test tube rack.", "Place the tube in the rack.",
                       "Put the vial into the tube holder.", "Move the test tube to the rack"],
    "stir_beaker": ["Use the glass rod to stir the solution in the beaker.", "Mix the beaker's contents with the rod.",
                    "Stir the beaker using the stirring rod.",
                    "With the rod, stir the solution in the beaker"],
    "grind_in_mortar": ["Use the pestle to grind in the mortar.", "Crush the powder in the mortar with a pestle.",
                        "Grind the sample in the mortar.",
                        "Pulverize the sample in the mortar using the pestle"],
    "flask_onto_stirrer": ["Place the erlenmeyer flask on the stirrer.", "Put the conical flask onto the stir plate.",
                           "Grab the Erlenmeyer flask and set it on top of the magnetic stirrer.",
                           "Pick up the conical flask and put it on the hot plate"],
    "dropper_over_tube": ["Position the dropper tip just over the opening of the test tube.",
                          "Hold the pipette right above the test tube.",
                          "Keep the dropper's tip above the tube's opening.",
                          "Hover the pipette just above the tube"],
}


def check_plan(template, task):
    intent, obj, dst, modes = EXPECTED[task]
    assert (template.intent.kind, template.intent.obj, template.intent.dst) == (intent, obj, dst)
    got = {c.id: c.mode for c in template.constraints}
    for cid, mode in modes.items():
        assert got.get(cid) == mode, (cid, got)
    for s in template.subtasks:
        for field, kind in (("precondition", "condition"), ("postcondition", "condition"), ("cost", "cost"),
                            ("execution", "action")):
            src = getattr(s, field)
            if src:
                sandbox.check(src, api_names(kind))
        assert (s.action == "move") == bool(s.cost)


@pytest.mark.parametrize("task", sorted(EXPECTED))
def test_benchmark_instructions(fakes, task):
    check_plan(build(fakes.SCENES[task][0]), task)


@pytest.mark.parametrize("task,text", [(t, p) for t, ps in PARAPHRASES.items() for p in ps])
def test_paraphrases(task, text):
    check_plan(build(text), task)


@pytest.mark.parametrize("text", ["", "Sing a song.", "Open the toaster."[:0] + "Dance with the mug."])
def test_not_understood(text):
    with pytest.raises(PlanningError):
        parse(text)


def test_the_seven_modules_have_versioned_prompts():
    assert len(MODULES) == 7
    for m in MODULES:
        text = load_prompt(m).template
        assert text.startswith("# ") and "v1" in text.splitlines()[0]


def test_modules_plan_from_the_template_backend(fakes):
    plan = TaskModules(TemplateBackend()).plan(fakes.SCENES["dropper_over_tube"][0])
    assert plan.subtasks[0].action == "open_gripper" and plan.subtasks[0].cost == ""
    moves = [s for s in plan.subtasks if s.action == "move"]
    assert moves and all(s.cost and s.timeout_s > 0 for s in moves)
    assert {c.id for c in plan.constraints} == {"dropper/body", "dropper/tip", "test_tube/opening"}
    d = plan.to_dict()
    assert d["subtasks"][1]["constraints"] == ["dropper/body", "dropper/tip"]


class ScriptedLLM:
    """A planning backend that writes bad code first."""

    name = "scripted"

    def __init__(self, bad_code):
        self.inner = TemplateBackend()
        self.bad_code = bad_code
        self.requests = []

    def ask(self, request: Request):
        self.requests.append(request)
        if request.kind == "preconditions_building" and request.inputs.get("subtask_index") == 1 \
                and "previous_error" not in request.inputs:
            return {"code": self.bad_code}
        return self.inner.ask(request)


def test_refused_code_is_sent_back_once_with_the_reason(fakes):
    llm = ScriptedLLM("import os\nret_val = True")
    plan = TaskModules(llm).plan(fakes.SCENES["mug_to_plate"][0])
    repair = [r for r in llm.requests if "previous_error" in r.inputs]
    assert len(repair) == 1 and "import" in repair[0].inputs["previous_error"]
    assert "refused" in repair[0].prompt
    assert "import" not in plan.subtasks[1].precondition


def test_code_refused_twice_names_module_and_construct(fakes):
    class Bad(ScriptedLLM):
        def ask(self, request):
            if request.kind == "cost_function_building":
                return {"code": "ret_val = reach_cost(get_constraint('ghost/part'))"}
            return self.inner.ask(request)

    with pytest.raises(ModuleError) as info:
        TaskModules(Bad("")).plan(fakes.SCENES["mug_to_plate"][0])
    assert "cost_function_building" in str(info.value) and "ghost/part" in str(info.value)


def test_template_backend_refuses_vision_and_foreign_subtasks():
    b = TemplateBackend()
    with pytest.raises(MLLMError, match="vision"):
        b.ask(Request(kind="extract", prompt="", schema={}))
    with pytest.raises(MLLMError, match="not one of its own"):
        b.ask(Request(kind="preconditions_building", prompt="", schema={},
                      inputs={"instruction": "Open the drawer.", "subtask_index": 0, "subtask": "dance"}))
