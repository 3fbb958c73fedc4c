"""What the reasoner logs to rerun.

| entity | what | when |
|---|---|---|
| reasoner/log | the task's and each subtask's state, stage and cause (text log) | at every change |
| reasoner/plan | the plan: instruction, constraint queries, subtasks with their states (markdown) | at every change |
| reasoner/program/<n>_<action> | a subtask's generated programs: precondition, cost, execution, postcondition | after planning |
| world/constraints/grounded | the grounded constraint points, labelled with their ids | at each grounding |
| world/constraints/tracked | the tracked constraint points, labelled id (state), coloured by state | `track_hz` |

Each line names the episode and its sim time, so a line in the log finds its place on the timeline.
"""

from __future__ import annotations

import logging

import numpy as np

from resem3d import viz

log = logging.getLogger("resem3d.reasoner.viz")

STATE_COLORS = {"tracked": (0, 220, 0), "occluded": (255, 170, 0), "lost": (255, 0, 0), "static": (0, 160, 255)}
LEVELS = {"FAILED": "ERROR", "CANCELLED": "WARN", "SUCCEEDED": "INFO", "RUNNING": "INFO", "PENDING": "DEBUG"}


def plan_markdown(plan, status) -> str:
    """The plan and the subtasks' states as a markdown document."""
    lines = [f"# {status.instruction or plan.instruction}", "",
             f"**{status.state}** {status.stage}" + (f" — {status.failure}: {status.message}" if status.failure
                                                     else (f" — {status.message}" if status.message else "")),
             "", "## Subtasks", "", "| # | subtask | action | state | tries | cause |", "|---|---|---|---|---|---|"]
    states = {s.index: s for s in status.subtasks}
    for s in plan.subtasks:
        st = states.get(s.index)
        lines.append(f"| {s.index + 1} | {s.description} | {s.action} | {st.state if st else ''} | "
                     f"{st.attempts if st else 0} | {(st.failure + ': ' + st.message) if st and st.failure else ''} |")
    lines += ["", "## Constraints", ""]
    for c in plan.constraints:
        what = "/".join(x for x in (c.object, c.part, c.region) if x)
        lines.append(f"- `{c.id}`: {what} (refinement: {c.mode})" + (f" — {c.description}" if c.description else ""))
    if plan.backend:
        lines += ["", f"planner: {plan.backend}"]
    return "\n".join(lines)


def program_markdown(sub) -> str:
    parts = [f"# {sub.index + 1}. {sub.description}", "", f"action: `{sub.action}`, timeout {sub.timeout_s:g} s",
             "constraints: " + (", ".join(f"`{c}`" for c in sub.constraints) or "none")]
    for title, src in (("precondition", sub.precondition), ("cost", sub.cost), ("execution", sub.execution),
                       ("postcondition", sub.postcondition)):
        if src:
            parts += ["", f"## {title}", "", "```python", src.rstrip(), "```"]
    return "\n".join(parts)


class ReasonerViz:
    def __init__(self, rec, *, track_hz: float = 5.0, episodes: viz.Episodes = viz.EPISODES) -> None:
        self.rec = rec
        self.track_rate = viz.RateLimit(track_hz)
        self.episodes = episodes
        self.errors = 0
        self._seen: dict = {}
        self._plan_id = None

    def _guard(self, fn, *args) -> None:
        if self.rec is None:
            return
        try:
            fn(*args)
        except Exception as exc:  # logging must never stop a task
            self.errors += 1
            if self.errors in (1, 10, 100):
                log.warning("rerun logging failed (%d so far): %s", self.errors, exc)

    def text(self, line: str, level: str = "INFO", sim_time: float = 0.0) -> None:
        def go():
            import rerun as rr

            ep = viz.set_time(self.rec, sim_time, 0, self.episodes)
            self.rec.log("reasoner/log", rr.TextLog(f"[episode {ep.episode}, sim {sim_time:.2f} s] {line}",
                                                    level=level))
        self._guard(go)

    def status(self, program, sim_time: float) -> None:
        """After an event of `program` (a TaskProgram): lines for what changed, the plan document."""
        self._guard(self._status, program, sim_time)

    def _status(self, program, sim_time: float) -> None:
        import rerun as rr

        st = program.status
        key = (st.task_id, st.state, st.stage, st.failure, st.message)
        if self._seen.get("task") != key:
            self._seen["task"] = key
            cause = f" {st.failure}" if st.failure else ""
            msg = f": {st.message}" if st.message else ""
            self.text(f"task {st.task_id} {st.state} {st.stage}{cause}{msg}", LEVELS.get(st.state, "INFO"), sim_time)
        for s in st.subtasks:
            k = (st.task_id, s.index)
            v = (s.state, s.stage, s.attempts, s.failure, s.message)
            if self._seen.get(k) != v:
                self._seen[k] = v
                cause = f" cause {s.failure}" if s.failure else ""
                msg = f": {s.message}" if s.message else ""
                self.text(f"{s.index + 1}. {s.description}: {s.state} {s.stage} (try {s.attempts}){cause}{msg}",
                          "WARN" if s.failure and s.state != "FAILED" else LEVELS.get(s.state, "INFO"), sim_time)
        plan = program.plan
        if plan is None:
            return
        viz.set_time(self.rec, sim_time, 0, self.episodes)
        self.rec.log("reasoner/plan", rr.TextDocument(plan_markdown(plan, st), media_type=rr.MediaType.MARKDOWN))
        if self._plan_id != (st.task_id, id(plan)):
            self._plan_id = (st.task_id, id(plan))
            for sub in plan.subtasks:
                self.rec.log(f"reasoner/program/{sub.index + 1}_{sub.action}",
                             rr.TextDocument(program_markdown(sub), media_type=rr.MediaType.MARKDOWN))

    def grounded(self, constraints, sim_time: float) -> None:
        """Grounded constraint points (GroundedConstraint), labelled with their ids."""
        def go():
            import rerun as rr

            pts = [(c.id, np.asarray(c.position, float)) for c in constraints
                   if c.position is not None and np.isfinite(c.position).all()]
            if not pts:
                return
            viz.set_time(self.rec, sim_time, 0, self.episodes)
            self.rec.log("world/constraints/grounded", rr.Points3D(
                [p for _, p in pts], labels=[i for i, _ in pts], radii=0.012, colors=[(255, 255, 255)] * len(pts)))
        self._guard(go)

    def tracked(self, points: dict, sim_time: float, wall_ns: int = 0) -> None:
        """Tracked points {id: (position, state)} (rate-limited)."""
        if self.rec is None or not points or not self.track_rate.ready():
            return

        def go():
            import rerun as rr

            viz.set_time(self.rec, sim_time, wall_ns, self.episodes)
            items = sorted(points.items())
            self.rec.log("world/constraints/tracked", rr.Points3D(
                [np.asarray(p, float) for _, (p, _) in items], radii=0.008,
                labels=[f"{i} ({s})" for i, (_, s) in items],
                colors=[STATE_COLORS.get(s, (200, 200, 200)) for _, (_, s) in items]))
        self._guard(go)
