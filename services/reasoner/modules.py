"""The seven modules of the task program, each a versioned prompt file
(`prompts/<module>.v1.txt`) and a function that renders it, asks the backend,
validates the structured answer and returns typed artefacts.

TaskPlanner -> subtask strings; ConstraintExtraction -> which object parts to
ground; ConstraintRefinement -> refinement mode (and region) per constraint;
SubtaskExecution -> the action code of a subtask (``ret_val = execute_motion()``
or a gripper command) and its time limit; PreconditionsBuilding,
CostFunctionBuilding, PostconditionsBuilding -> sandboxed code strings.

Every code answer is checked by the sandbox against the API of its kind and
for constraint ids that were not grounded; a refused answer is sent back once
(``repairs``) with the reason, then `ModuleError` names the module, the
subtask and the offending construct.
"""

from __future__ import annotations

import ast
import string
from dataclasses import asdict, dataclass, field
from importlib import resources
from typing import Any

from resem3d.reasoner import sandbox
from resem3d.reasoner.mllm import schemas
from resem3d.reasoner.mllm.base import MLLM, MLLMError, Request
from resem3d.reasoner.primitives import ACTION_NAMES, ProgramKind, api_names, describe_api
from resem3d.reasoner.vocabulary import PartRef, canonical, constraint_id

MODULES = ("task_planner", "constraint_extraction", "constraint_refinement", "preconditions_building",
           "cost_function_building", "subtask_execution", "postconditions_building")
PROMPT_VERSION = "v1"
CONSTRAINT_FUNCTIONS = ("get_constraint", "get_constraint_init", "get_constraint_first", "get_constraint_grasped",
                        "get_constraint_normal", "constraint_tracked", "swept_angle")
# The pseudo-subtask PostconditionsBuilding is asked about for the task's end state.
GOAL_SUBTASK = ("the end state the whole instruction asks for, checked from a fresh view after the last subtask "
                "(for example: the object rests upright on the target)")
ACTION_OF = {"execute_motion": "move", "open_gripper": "open_gripper", "close_gripper": "close_gripper",
             "go_home": "home"}


def _norm(name: str) -> str:
    return "_".join(str(name or "").strip().lower().replace("-", " ").split())


class ModuleError(RuntimeError):
    def __init__(self, module: str, message: str) -> None:
        self.module = module
        super().__init__(f"{module}: {message}")


def load_prompt(name: str, version: str = PROMPT_VERSION) -> string.Template:
    text = resources.files("resem3d.reasoner").joinpath("prompts", f"{name}.{version}.txt").read_text()
    return string.Template(text)


@dataclass
class ConstraintQuery:
    id: str
    object: str
    part: str = ""
    region: str = ""
    mode: str = "none"
    description: str = ""
    subtasks: list[int] = field(default_factory=list)

    def ref(self) -> PartRef:
        return PartRef(self.part, self.region, self.mode)  # type: ignore[arg-type]


@dataclass
class SubtaskPlan:
    index: int
    description: str
    action: str
    execution: str
    precondition: str
    postcondition: str
    cost: str = ""
    timeout_s: float = 20.0
    constraints: list[str] = field(default_factory=list)


@dataclass
class TaskPlan:
    instruction: str
    subtasks: list[SubtaskPlan]
    constraints: list[ConstraintQuery]
    backend: str = ""
    goal: str = ""                # condition code: the end state the instruction asks for ("" = none)

    def to_dict(self) -> dict[str, Any]:
        return {"instruction": self.instruction, "backend": self.backend,
                "constraints": [asdict(c) for c in self.constraints],
                "subtasks": [asdict(s) for s in self.subtasks], "goal": self.goal}

    def constraint(self, cid: str) -> ConstraintQuery:
        for c in self.constraints:
            if c.id == cid:
                return c
        raise KeyError(cid)


def first_grounding_refs(source: str) -> list[str]:
    """Constraint ids a program reads with get_constraint_first: points it compares with where
    they were first grounded, i.e. points the task is meant to have moved."""
    return constraint_refs(source, functions=("get_constraint_first",))


def constraint_refs(source: str, functions=CONSTRAINT_FUNCTIONS) -> list[str]:
    """Constraint ids a program names: the constant first arguments of calls to `functions`
    (by default every constraint lookup), in order of first appearance."""
    out: list[str] = []
    for node in ast.walk(sandbox.parse_source(source)):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in functions
                and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            if node.args[0].value not in out:
                out.append(node.args[0].value)
    return out


class TaskModules:
    """The seven modules over one backend."""

    def __init__(self, backend: MLLM, *, default_timeout_s: float = 20.0, repairs: int = 1,
                 prompt_version: str = PROMPT_VERSION) -> None:
        self.backend = backend
        self.default_timeout_s = default_timeout_s
        self.repairs = repairs
        self.version = prompt_version
        self.prompts = {m: load_prompt(m, prompt_version) for m in MODULES}

    def _ask(self, module: str, schema: dict[str, Any], fields: dict[str, Any], inputs: dict[str, Any]) -> dict:
        prompt = self.prompts[module].safe_substitute({k: str(v) for k, v in fields.items()})
        try:
            return self.backend.ask(Request(kind=module, prompt=prompt, schema=schema, inputs=inputs))
        except MLLMError as exc:
            raise ModuleError(module, str(exc)) from exc

    # -- 1 ----------------------------------------------------------------------
    def task_planner(self, instruction: str) -> list[str]:
        answer = self._ask("task_planner", schemas.TASK_PLANNER, {"instruction": instruction},
                           {"instruction": instruction})
        return [s.strip() for s in answer["subtasks"]]

    # -- 2 ----------------------------------------------------------------------
    def constraint_extraction(self, instruction: str, subtasks: list[str]) -> list[ConstraintQuery]:
        listing = "\n".join(f"{i}. {s}" for i, s in enumerate(subtasks))
        answer = self._ask("constraint_extraction", schemas.CONSTRAINT_EXTRACTION,
                           {"instruction": instruction, "subtasks": listing},
                           {"instruction": instruction, "subtasks": subtasks})
        out: dict[str, ConstraintQuery] = {}
        for c in answer["constraints"]:
            obj = canonical(c["object"])
            ref = PartRef(_norm(c.get("part", "")), _norm(c.get("region", "")))
            cid = constraint_id(obj, ref)
            q = out.setdefault(cid, ConstraintQuery(cid, obj, ref.part, ref.region, "none", ref.describe(obj)))
            q.subtasks = sorted(set(q.subtasks) | {int(i) for i in c.get("subtasks", [])})
        if not out:
            raise ModuleError("constraint_extraction", "no constraints listed")
        return list(out.values())

    # -- 3 ----------------------------------------------------------------------
    def constraint_refinement(self, instruction: str, queries: list[ConstraintQuery]) -> list[ConstraintQuery]:
        listing = "\n".join(f"- {q.id}: {q.description}" for q in queries)
        answer = self._ask("constraint_refinement", schemas.CONSTRAINT_REFINEMENT,
                           {"instruction": instruction, "constraints": listing},
                           {"instruction": instruction, "constraints": [asdict(q) for q in queries]})
        by_id = {q.id: q for q in queries}
        for r in answer["refinements"]:
            q = by_id.get(r["id"])
            if q is None:
                raise ModuleError("constraint_refinement", f"unknown constraint id {r['id']!r}; "
                                                           f"known: {sorted(by_id)}")
            q.mode = r["mode"]
            if r.get("region") and q.mode == "geometric" and not q.region:
                q.region = _norm(r["region"])
        out: list[ConstraintQuery] = []
        for q in queries:
            new_id = constraint_id(q.object, q.ref())
            if new_id != q.id:
                q.id = new_id
            q.description = q.ref().describe(q.object)
            out.append(q)
        return out

    # -- 4-7 --------------------------------------------------------------------
    def _code(self, module: str, kind: ProgramKind, instruction: str, subtasks: list[str], index: int,
              queries: list[ConstraintQuery], extra: dict[str, Any] | None = None) -> dict[str, Any]:
        ids = [q.id for q in queries]
        fields = {"instruction": instruction, "subtask": subtasks[index], "index": index,
                  "constraints": ", ".join(ids), "api": describe_api(kind)}
        inputs = {"instruction": instruction, "subtasks": subtasks, "subtask_index": index,
                  "subtask": subtasks[index], "constraints": ids}
        if extra:
            inputs.update(extra)
        error = ""
        for attempt in range(self.repairs + 1):
            prompt_fields = dict(fields)
            if error:
                inputs["previous_error"] = error
                prompt_fields["subtask"] = f"{subtasks[index]}\n(Your previous code was refused: {error}. Fix it.)"
            answer = self._ask(module, schemas.CODE, prompt_fields, dict(inputs))
            code = answer["code"]
            try:
                sandbox.check(code, api_names(kind))
                unknown = [c for c in constraint_refs(code) if c not in ids]
                if unknown:
                    raise sandbox.SandboxError(f"unknown constraint id(s) {unknown}; grounded: {ids}",
                                               construct="constraint")
                if kind == "action":
                    calls = [n.func.id for n in ast.walk(sandbox.parse_source(code))
                             if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id in ACTION_NAMES]
                    if len(calls) != 1:
                        raise sandbox.SandboxError(f"execution code must call exactly one of {list(ACTION_NAMES)}, "
                                                   f"calls {calls}", construct="action")
                    answer["_action"] = ACTION_OF[calls[0]]
                return answer
            except sandbox.SandboxError as exc:
                error = str(exc)
        raise ModuleError(module, f"subtask {index} ({subtasks[index]!r}): code refused: {error}")

    def subtask_execution(self, instruction: str, subtasks: list[str], index: int,
                          queries: list[ConstraintQuery]) -> tuple[str, str, float]:
        answer = self._code("subtask_execution", "action", instruction, subtasks, index, queries)
        timeout = answer.get("timeout_s", self.default_timeout_s)
        if not isinstance(timeout, (int, float)) or isinstance(timeout, bool) or not 0 < timeout <= 600:
            raise ModuleError("subtask_execution", f"subtask {index}: timeout_s {timeout!r} is not in (0, 600]")
        return answer["code"], answer["_action"], float(timeout)

    def preconditions_building(self, instruction: str, subtasks: list[str], index: int,
                               queries: list[ConstraintQuery]) -> str:
        return self._code("preconditions_building", "condition", instruction, subtasks, index, queries)["code"]

    def cost_function_building(self, instruction: str, subtasks: list[str], index: int,
                               queries: list[ConstraintQuery]) -> str:
        return self._code("cost_function_building", "cost", instruction, subtasks, index, queries)["code"]

    def postconditions_building(self, instruction: str, subtasks: list[str], index: int,
                                queries: list[ConstraintQuery]) -> str:
        return self._code("postconditions_building", "condition", instruction, subtasks, index, queries)["code"]

    def goal_building(self, instruction: str, subtasks: list[str], queries: list[ConstraintQuery]) -> str:
        """The task's end state as condition code: PostconditionsBuilding asked once more, for the
        pseudo-subtask GOAL_SUBTASK after the last one. The program checks it on a fresh grounding
        once every subtask has succeeded. An empty answer ("" or "ret_val = True") means the
        backend knows no end state it can see (a temporal one such as a stirred beaker)."""
        code = self._code("postconditions_building", "condition", instruction, [*subtasks, GOAL_SUBTASK],
                          len(subtasks), queries)["code"]
        return "" if code.strip() in ("", "ret_val = True") else code

    # -- everything ---------------------------------------------------------------
    def plan(self, instruction: str) -> TaskPlan:
        subtasks = self.task_planner(instruction)
        queries = self.constraint_extraction(instruction, subtasks)
        queries = self.constraint_refinement(instruction, queries)
        plans = [self.build_subtask(instruction, subtasks, i, queries) for i in range(len(subtasks))]
        goal = self.goal_building(instruction, subtasks, queries)
        return TaskPlan(instruction, plans, queries, backend=getattr(self.backend, "name", ""), goal=goal)

    def build_subtask(self, instruction: str, subtasks: list[str], i: int,
                      queries: list[ConstraintQuery]) -> SubtaskPlan:
        execution, action, timeout = self.subtask_execution(instruction, subtasks, i, queries)
        pre = self.preconditions_building(instruction, subtasks, i, queries)
        cost = self.cost_function_building(instruction, subtasks, i, queries) if action == "move" else ""
        post = self.postconditions_building(instruction, subtasks, i, queries)
        used: list[str] = []
        for src in (pre, cost, post):
            for c in constraint_refs(src):
                if c not in used:
                    used.append(c)
        return SubtaskPlan(i, subtasks[i], action, execution, pre, post, cost, timeout, used)
