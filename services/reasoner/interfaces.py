"""What the reasoner needs from the other services, as small Protocols.

The reasoner's core talks to three things and nothing else:

* a `WorldView` (robot and tracked-constraint state, and the clock),
* a `PerceptionClient` (numbered part labels on the latest frame, region
  refinement, handing constraints to the tracker),
* a `ControllerClient` (optimise a `CostSpec` until told otherwise; gripper).

The bus adapter (`service.py`) implements them over Zenoh; tests use in-memory
fakes. Frames: every 3-D point is in the world frame, metres. Quaternions are
scalar-first (w, x, y, z), as in `proto/common.proto`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Protocol, Sequence, runtime_checkable

import numpy as np

from resem3d.reasoner.costs import CostSpec

TrackStateName = Literal["tracked", "occluded", "lost", "static"]
RefineMode = Literal["none", "geometric", "positional"]


@dataclass(frozen=True)
class Pose:
    position: np.ndarray          # (3,)
    quat: np.ndarray              # (4,) w, x, y, z

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", np.asarray(self.position, dtype=float).reshape(3))
        q = np.asarray(self.quat, dtype=float).reshape(4)
        n = float(np.linalg.norm(q))
        object.__setattr__(self, "quat", q / n if n > 0 else np.array([1.0, 0.0, 0.0, 0.0]))


@dataclass(frozen=True)
class ConstraintObservation:
    """Where the tracker currently sees a constraint point."""

    id: str
    position: np.ndarray          # (3,)
    state: TrackStateName = "tracked"


@dataclass(frozen=True)
class PartLabel:
    """One numbered label of the part-level visual prompt."""

    number: int
    pixel: tuple[float, float]            # (u, v) label position in the image
    point: np.ndarray | None = None       # its 3-D point (world), None without depth
    area: int = 0                         # merged-mask pixel count
    normal: np.ndarray | None = None      # unit normal of the plane fitted to its 3-D points, towards the camera
    box: tuple[np.ndarray, np.ndarray] | None = None   # (lo, hi) world box of its 3-D points (PartLabel.box_lo/hi)


@dataclass
class PartLabels:
    """The numbered visual prompt of one frame (reference-facts 1.b)."""

    frame_id: str
    labels: dict[int, PartLabel]
    image: np.ndarray | bytes | None = None   # RGB array or PNG bytes with the numbers drawn (what the MLLM sees)
    masks: dict[int, np.ndarray] | None = None   # merged label masks (for the oracle), optional
    image_size: tuple[int, int] = (0, 0)  # (width, height)


@dataclass(frozen=True)
class GridAffine:
    """The bbox-crop-resize map of geometric refinement (reference-facts 1.c)."""

    left: float
    top: float
    scale_x: float
    scale_y: float
    offset_x: float
    offset_y: float

    def to_canvas(self, x: float, y: float) -> tuple[float, float]:
        return ((x - self.left) / self.scale_x + self.offset_x, (y - self.top) / self.scale_y + self.offset_y)

    def to_image(self, xs: float, ys: float) -> tuple[float, float]:
        return ((xs - self.offset_x) * self.scale_x + self.left, (ys - self.offset_y) * self.scale_y + self.top)


@dataclass
class GridLabels:
    """The 4x4 label grid over one part's normalised mask."""

    frame_id: str
    source_label: int
    cells: dict[int, tuple[float, float]]     # grid label -> centroid on the canvas
    extracted_cell: int | None                # the grid label holding the part-level point
    affine: GridAffine | None = None
    image: np.ndarray | bytes | None = None   # the canvas with the grid labels drawn (array or PNG)
    images: list = field(default_factory=list)  # extra context images (arrays or PNG bytes), optional


@dataclass
class GroundedConstraint:
    """A constraint point the reasoner grounded, handed to the tracker."""

    id: str                       # "<object>/<name>", e.g. "mug/handle"
    object: str
    part: str
    region: str
    kind: Literal["part", "region"]
    label: int                    # the numbered part label it came from
    frame_id: str
    position: np.ndarray
    pixel: tuple[float, float] | None = None
    grid_labels: tuple[int, ...] = ()
    normal: np.ndarray | None = None        # of its part label's surface (PartLabel.normal), when known
    box: tuple[np.ndarray, np.ndarray] | None = None   # world box of its labels' 3-D points at grounding, when known


@runtime_checkable
class WorldView(Protocol):
    def time(self) -> float:
        """Seconds on the simulator (robot) clock."""

    def wait(self, seconds: float) -> None:
        """Block until the world has moved on by about `seconds` (next state)."""

    def ee_pose(self) -> Pose:
        """Tool frame in the world."""

    def gripper_closed(self) -> bool:
        """The last gripper command was close (and it finished)."""

    def grasped(self) -> bool | None:
        """The gripper reports holding something (fingers stopped on an object); None if unknown."""

    def base_position(self) -> np.ndarray:
        """The robot's base in the world (used to tell 'towards the robot')."""

    def constraint(self, cid: str) -> ConstraintObservation | None:
        """The tracked position of constraint `cid`; None if not tracked."""

    # Optional: ``table_height() -> float | None``, the support surface's height; without it the
    # primitives use the lowest grounded constraint point.


@runtime_checkable
class PerceptionClient(Protocol):
    def extract_labels(self) -> PartLabels:
        """Segment the latest frame; numbered labels with their 3-D points."""

    def geometric_grid(self, frame_id: str, label: int, more: Sequence[int] = ()) -> GridLabels:
        """Grid labels over the mask of `label` united with those of `more` (other labels of the same
        object; geometric refinement, forward map)."""

    def grid_point(self, frame_id: str, label: int, cells: Sequence[int], more: Sequence[int] = ()) -> np.ndarray | None:
        """3-D point of the chosen grid cells of that grid (inverse map, lift, mean); None if unknown."""

    def positional_point(self, frame_id: str, label: int, more: Sequence[int] = (),
                         method: str = "") -> np.ndarray | None:
        """Positional refinement of `label` (its mask united with those of `more`, other labels of
        the same object): the centre of its opening at rim height; `method` overrides the
        configured one ("hole": a hole through a flat top)."""

    def track(self, constraints: Sequence[GroundedConstraint]) -> None:
        """Replace the set of constraint points the tracker follows."""


@runtime_checkable
class ControllerClient(Protocol):
    def track(self, spec: CostSpec, exempt: Sequence[np.ndarray] = (),
              boxes: Sequence[tuple[np.ndarray, np.ndarray]] = ()) -> None:
        """Start (or update the target of) closed-loop optimisation of `spec`; returns at once. `exempt`,
        `boxes`: world points and (lo, hi) boxes of the objects the motion is meant to touch, which the
        controller leaves out of its scene field (its collision term would keep the arm off them)."""

    def hold(self) -> None:
        """Stop moving: zero joint velocity, keep the gripper as it is."""

    def gripper(self, action: Literal["open", "close"], timeout_s: float) -> bool:
        """Open or close the gripper; True when it finished within `timeout_s`."""

    def home(self, timeout_s: float) -> bool:
        """Move to the home configuration; True when reached."""

    # Optional: ``stalled() -> bool``, the controller reports that the current goal's cost has
    # stopped decreasing (the program then ends the subtask as a CONTROLLER failure at once).
