"""Every Zenoh key expression of the system, in one place.

| key | message | direction |
|---|---|---|
| resem3d/<robot>/camera/<camera>/rgbd | RgbdFrame | simulator -> perception, reasoner |
| resem3d/<robot>/camera/<camera>/ground_truth | GroundTruth (sim.proto) | simulator -> oracle backends, scoring only |
| resem3d/<robot>/joint_state | JointState | simulator -> controller, reasoner |
| resem3d/<robot>/cmd/joint_velocity | JointVelocityCommand | controller -> simulator |
| resem3d/<robot>/cmd/gripper | GripperCommand | controller, reasoner -> simulator |
| resem3d/<robot>/estop | EmergencyStop | anyone -> controller, simulator |
| resem3d/<robot>/constraints/<task> | ConstraintSet | perception -> controller, reasoner |
| resem3d/<robot>/task/status | TaskStatus | reasoner -> anyone |
| resem3d/<robot>/controller/cost | CostSpec (controller.proto) | reasoner -> controller |
| resem3d/<robot>/controller/status | ControllerStatus (controller.proto) | controller -> reasoner |
| resem3d/sim/clock | Header | simulator -> anyone |
| resem3d/sim/episode | Episode | simulator -> anyone: at each reset and once a second |
| resem3d/sim/<verb> | queryable: reset, evaluate, disturb, ground_truth | reasoner, benchmarks -> simulator |
| resem3d/perception/<verb> | queryable: extract, refine, track | reasoner -> perception |
| resem3d/reasoner/task | queryable: TaskRequest -> TaskStatus | CLI -> reasoner |
| resem3d/health/<service> | liveliness token | every service |
| resem3d/jobs/<service>/<id> | job progress | reconstruction, trainer |
"""

from __future__ import annotations

import re

ROOT = "resem3d"
_NAME = re.compile(r"^[A-Za-z0-9_\-.]+$")


def _part(value: str, what: str) -> str:
    if not _NAME.match(value or ""):
        raise ValueError(f"{what} {value!r} is not a valid key part: use letters, digits, '_', '-', '.'")
    return value


def rgbd(robot: str, camera: str) -> str:
    return f"{ROOT}/{_part(robot, 'robot')}/camera/{_part(camera, 'camera')}/rgbd"


def ground_truth(robot: str, camera: str) -> str:
    return f"{ROOT}/{_part(robot, 'robot')}/camera/{_part(camera, 'camera')}/ground_truth"


def joint_state(robot: str) -> str:
    return f"{ROOT}/{_part(robot, 'robot')}/joint_state"


def cmd_joint_velocity(robot: str) -> str:
    return f"{ROOT}/{_part(robot, 'robot')}/cmd/joint_velocity"


def cmd_gripper(robot: str) -> str:
    return f"{ROOT}/{_part(robot, 'robot')}/cmd/gripper"


def estop(robot: str) -> str:
    return f"{ROOT}/{_part(robot, 'robot')}/estop"


def constraints(robot: str, task: str) -> str:
    return f"{ROOT}/{_part(robot, 'robot')}/constraints/{_part(task, 'task')}"


def task_status(robot: str) -> str:
    return f"{ROOT}/{_part(robot, 'robot')}/task/status"


SIM_CLOCK = f"{ROOT}/sim/clock"


def sim(verb: str) -> str:
    return f"{ROOT}/sim/{_part(verb, 'verb')}"


def perception(verb: str) -> str:
    return f"{ROOT}/perception/{_part(verb, 'verb')}"


REASONER_TASK = f"{ROOT}/reasoner/task"


def health(service: str) -> str:
    return f"{ROOT}/health/{_part(service, 'service')}"


HEALTH_ALL = f"{ROOT}/health/*"


def job(service: str, job_id: str) -> str:
    return f"{ROOT}/jobs/{_part(service, 'service')}/{_part(job_id, 'job id')}"


def controller_cost(robot: str) -> str:
    """CostSpec (controller.proto): reasoner -> controller."""
    return f"{ROOT}/{_part(robot, 'robot')}/controller/cost"


def controller_status(robot: str) -> str:
    """ControllerStatus (controller.proto): controller -> anyone."""
    return f"{ROOT}/{_part(robot, 'robot')}/controller/status"


SIM_EPISODE = f"{ROOT}/sim/episode"
"""Episode (episode.proto): simulator -> anyone, at every reset and once a second."""


def scene_field(robot: str) -> str:
    """SceneField (scene_field.proto): the scene distance field builder -> controller."""
    return f"{ROOT}/{_part(robot, 'robot')}/scene/field"
