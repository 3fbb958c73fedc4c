"""The reasoner: ReSem3D's task program (issue #5).

Pure core (no Zenoh):

| module | what |
|---|---|
| `sandbox` | whitelisting checker and guarded runner for generated code (`check`, `Program`, `SandboxError`) |
| `primitives` | the primitive API programs call, bound to a `WorldView` (`Primitives`, `api_names(kind)`) |
| `costs` | `CostSpec` / `CostTerm`: what cost programs return, what the controller optimises |
| `interfaces` | Protocols of what the reasoner needs: `WorldView`, `PerceptionClient`, `ControllerClient` |
| `mllm` | one `MLLM.ask(Request)` interface: `OpenAIBackend`, `OracleBackend`, `ReplayBackend` |
| `planner` | the offline task-template planner (`build`, `parse`, `TemplateBackend`) |
| `modules` | the seven modules, prompt files `prompts/<module>.v1.txt` (`TaskModules.plan`) |
| `grounding` | extraction + refinement of constraint queries into 3-D points (`Grounder`) |
| `program` | the loop: backtracking, retry budget, self-correction, events (`TaskProgram`) |
| `cli` | ``resem3d policy check FILE`` and ``resem3d policy plan "instruction"`` |

Bus adapter: `service` (`ReasonerService`, run with ``python -m resem3d.reasoner``).

Offline use::

    from resem3d.reasoner.modules import TaskModules
    from resem3d.reasoner.planner import TemplateBackend
    from resem3d.reasoner.program import TaskProgram

    plan = TaskModules(TemplateBackend()).plan("Put the pen into the pen holder.")
    status = TaskProgram(TaskModules(TemplateBackend()), perception, controller, world,
                         vision=oracle_or_mllm).run("Put the pen into the pen holder.")
"""
