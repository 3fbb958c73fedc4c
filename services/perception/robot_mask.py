"""The arm in a camera's view: the depth of its surface per image cell, at the frame's joint state.

A real workcell knows where its robot is: the joint state and the URDF place
the arm's surface (`resem3d.robots.surface.RobotSurface`, the collision
geometry sampled every `spacing` m, the fingers at every opening), and the
camera's pose projects it. `RobotSilhouette.render(q, intrinsics, T_world_cam)`
gives a `RobotDepth`: per cell of `cell_px` x `cell_px` pixels, the camera depth
of the nearest arm sample, spread over the neighbouring cells that the samples'
spacing and `pad_m` cover (a min filter), +inf where the arm is not.

The tracker reads it (`LKTracker.update(..., robot=...)`): a point with the arm
in front of it is held (OCCLUDED) where it was, and LK features that land on
the arm are dropped. Why: the tracker's own occlusion test compares the depth
at a point's new pixel with its depth in the last frame, and a hand coming down
slowly over a point changes that depth a little every frame, so the point's
features rode on the hand. Traced in lockstep (grind_in_mortar, tuning seed
101): the hand descending on the pestle's handle passed in front of its head,
9 cm off the fingers (beyond the reasoner's 6 cm occlusion ball), the head's
point went with the hand to 13 cm from the true head, and the grasp carried it
from there: the head read 12 cm below the hand while the pestle lay level in
the fingers, so "turn its end down" held at once and the pestle circled 12 cm
above the mortar; every subtask succeeded, the simulator's check failed.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from resem3d.vision.geometry import Intrinsics

FAR = np.float32(1e6)          # "no arm here" in the grid (cv2's min filter wants finite values)


class RobotDepth:
    """The arm's nearest camera depth per cell; `at(uv)` reads it at pixels (inf: no arm)."""

    def __init__(self, grid: np.ndarray, cell_px: int) -> None:
        self.grid = grid
        self.cell_px = int(cell_px)

    def at(self, uv) -> np.ndarray:
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        h, w = self.grid.shape
        iu = np.floor(uv[:, 0] / self.cell_px).astype(int)
        iv = np.floor(uv[:, 1] / self.cell_px).astype(int)
        out = np.full(len(uv), np.inf)
        ok = (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
        z = self.grid[iv[ok], iu[ok]].astype(float)
        out[ok] = np.where(z < FAR, z, np.inf)
        return out

    def in_front(self, uv, z, margin: float) -> np.ndarray:
        """True where the arm lies more than `margin` m nearer the camera than depth(s) `z`."""
        z = np.broadcast_to(np.asarray(z, dtype=float), (len(np.asarray(uv).reshape(-1, 2)),))
        with np.errstate(invalid="ignore"):
            return np.isfinite(z) & (self.at(uv) < z - margin)

    def coverage(self) -> float:
        """The fraction of cells the arm covers."""
        return float((self.grid < FAR).mean())


class RobotSilhouette:
    """The arm's depth in the image at a joint state (see the module's docstring).

    `base_position`, `base_rotation`: the robot's base in the world (the
    workcell's mounting). `spacing`: the surface samples' spacing (m); `pad_m`:
    how far beyond its collision surface the arm is taken to reach (the visual
    meshes' small excess, the joint state's latency); `cell_px`: the grid's
    cell (px)."""

    def __init__(self, spec, base_position=(0.0, 0.0, 0.0), base_rotation=None, *, spacing: float = 0.01,
                 pad_m: float = 0.01, cell_px: int = 4) -> None:
        from resem3d.robots.surface import RobotSurface

        if cell_px < 1:
            raise ValueError(f"robot silhouette: cell_px = {cell_px} must be >= 1")
        if not (spacing > 0 and pad_m >= 0):
            raise ValueError(f"robot silhouette: spacing = {spacing} must be > 0 and pad_m = {pad_m} >= 0")
        self.surface = RobotSurface(spec, spacing=spacing)
        self.base_position = np.asarray(base_position, dtype=float).reshape(3)
        self.base_rotation = np.eye(3) if base_rotation is None else np.asarray(base_rotation, dtype=float)
        self.spacing = float(spacing)
        self.pad_m = float(pad_m)
        self.cell_px = int(cell_px)

    def render(self, q, intr: Intrinsics, T_world_cam: np.ndarray) -> RobotDepth:
        c = self.cell_px
        gh, gw = int(math.ceil(intr.height / c)), int(math.ceil(intr.width / c))
        grid = np.full((gh, gw), FAR, dtype=np.float32)
        pw = self.surface.points(q) @ self.base_rotation.T + self.base_position
        T = np.asarray(T_world_cam, dtype=float)
        pc = (pw - T[:3, 3]) @ T[:3, :3]                   # world -> camera (T is camera -> world)
        z = pc[:, 2]
        front = z > 0.05
        pc, z = pc[front], z[front]
        if len(z) == 0:
            return RobotDepth(grid, c)
        iu = np.floor((intr.fx * pc[:, 0] / z + intr.cx) / c).astype(int)
        iv = np.floor((intr.fy * pc[:, 1] / z + intr.cy) / c).astype(int)
        ok = (iu >= 0) & (iu < gw) & (iv >= 0) & (iv < gh)
        if not ok.any():
            return RobotDepth(grid, c)
        np.minimum.at(grid, (iv[ok], iu[ok]), z[ok].astype(np.float32))
        # fill the gaps between samples and add the pad: the reach of spacing + pad at the nearest
        # depth, in cells
        r = int(math.ceil(max(intr.fx, intr.fy) * (self.spacing + self.pad_m) / (float(z[ok].min()) * c)))
        r = min(max(r, 1), 8)
        grid = cv2.erode(grid, np.ones((2 * r + 1, 2 * r + 1), np.uint8))
        return RobotDepth(grid, c)


__all__ = ["RobotDepth", "RobotSilhouette"]
