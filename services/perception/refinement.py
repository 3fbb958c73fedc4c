"""Region-level refinement (reference-facts §1.c geometric, §1.d positional).

Geometric: the selected part's mask is cropped to its bounding box, resized
(nearest neighbour, PIL-exact) to fit 600x610 keeping its aspect, centred on a
640x640 canvas and cut by a 4x4 grid of 160-px cells; a cell is labelled when more
than 10% of it is foreground (the 1-px grid lines, drawn before counting as in the
official code, are not foreground); its label sits at the mean of its foreground
pixels; labels are numbered 1, 2, ... row-major. `forward` and `inverse` are the
exact affine maps between image and canvas.

The grid prompt (`grid_prompt_image`): given the frame's RGB (the service passes it),
the grid is drawn over the part's crop of the RGB image, resized and placed on the
canvas exactly as the mask is (so the cells and the affine maps are unchanged), with
the mask as an outline and the pixels off the mask dimmed, as the paper's figure
shows; so a vision model sees the part it is asked about. The numbers are red on a
white backing. Without RGB it is the official binary image (the mask in yellow on
purple).

Positional, faithful (`refine_positional(method="faithful")`): edge pixels (mask
pixels with a 4-neighbour inside the image that is not in the mask) lifted to 3-D;
Gaussian KDE of their heights (bandwidth factor 0.02, i.e. 0.02·std), evaluated on
300 points in [min, max]; the highest `find_peaks` peak (height ≥ 0.1) gives z*;
points with |z − z*| < 0.01 m; of those, points with z ≥ max z − 0.02 m; among their
pairs the one whose pixel midpoint is closest to the mask centroid (int-truncated
mean, ties keep the first pair); the result is the mean of the pair's 3-D points.
Where the official code has no guard (no KDE peak found: the peak lies at an end of
the grid) the grid's highest density is taken.

Positional, improved (`method="circle"`), selectable, not the default: takes the
edge points within `top_band` below the `top_rank`-th highest edge point (the rim;
the rank ignores a few outliers, and unlike a percentile it does not sink into the
table when the mask's edge is mostly elsewhere), fits a
horizontal circle to them (algebraic least squares, twice, dropping points over
3·MAD from the first fit) and returns its centre at the 90th-percentile height of
those points. Its edge is taken `inset` (2) px inside the mask, so that a mask that
spills a pixel or two over the silhouette (whose pixels see the table behind) and
the holes at depth edges do not put the rim on the table. It does not need both ends of a diameter to be visible, so it is not
pulled towards the camera by an opening seen at a slant.

Heights are along `up` (world +z by default); the official code's subtraction of
the robot's base position is a pure translation and changes no selection.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from resem3d.vision.geometry import Intrinsics, backproject, lift

BACKGROUND = (68, 1, 84)
FOREGROUND = (253, 231, 36)
GRID_GRAY = (160, 160, 160)


# -- geometric --------------------------------------------------------------------
@dataclass(frozen=True)
class GridNormalization:
    left: int
    top: int
    width: int
    height: int
    new_w: int
    new_h: int
    scale_x: float
    scale_y: float
    top_left_x: int
    top_left_y: int
    canvas_w: int = 640
    canvas_h: int = 640

    def forward(self, x, y):
        """Image pixel -> canvas pixel: x_s = (x − left)/scale_x + top_left_x (same for y)."""
        return (np.asarray(x, float) - self.left) / self.scale_x + self.top_left_x, \
               (np.asarray(y, float) - self.top) / self.scale_y + self.top_left_y

    def inverse(self, xs, ys):
        """Canvas pixel -> image pixel: x = (x_s − top_left_x)·scale_x + left (same for y)."""
        return (np.asarray(xs, float) - self.top_left_x) * self.scale_x + self.left, \
               (np.asarray(ys, float) - self.top_left_y) * self.scale_y + self.top


def normalize_mask(mask: np.ndarray, target=(640, 640), pad=(40, 30)) -> tuple[np.ndarray, GridNormalization]:
    """Crop to the bounding box, resize (nearest) to fit (W−pad_w)x(H−pad_h), centre on the canvas.

    Returns the canvas foreground (H_c x W_c bool) and the affine map.
    """
    mask = np.asarray(mask, dtype=bool)
    ys, xs = np.nonzero(mask)
    if xs.size == 0:
        raise ValueError("cannot refine an empty mask")
    cw, ch = target
    top, bottom, left, right = int(ys.min()), int(ys.max()), int(xs.min()), int(xs.max())
    width, height = right - left + 1, bottom - top + 1
    aspect = width / height
    rw, rh = cw - pad[0], ch - pad[1]
    new_h = rh
    new_w = int(rh * aspect)
    if new_w > rw:
        new_w = rw
        new_h = int(rw / aspect)
    new_w, new_h = max(new_w, 1), max(new_h, 1)
    crop = mask[top:bottom + 1, left:right + 1].astype(np.uint8)
    resized = cv2.resize(crop, (new_w, new_h), interpolation=cv2.INTER_NEAREST_EXACT).astype(bool)
    tlx, tly = (cw - new_w) // 2, (ch - new_h) // 2
    canvas = np.zeros((ch, cw), dtype=bool)
    canvas[tly:tly + new_h, tlx:tlx + new_w] = resized
    norm = GridNormalization(left, top, width, height, new_w, new_h, width / new_w, height / new_h,
                             tlx, tly, cw, ch)
    return canvas, norm


@dataclass
class GridCell:
    number: int
    row: int
    col: int
    canvas_x: float                  # mean of the cell's foreground pixels (canvas)
    canvas_y: float
    fg_px: int
    u: float = float("nan")          # the centroid mapped back to the image
    v: float = float("nan")
    position: np.ndarray | None = None


def grid_lines(canvas_w: int = 640, canvas_h: int = 640, grid=(4, 4)) -> tuple[list[int], list[int]]:
    cols, rows = grid
    cell_w, cell_h = canvas_w // cols, canvas_h // rows
    return [cell_w * i for i in range(1, cols)], [cell_h * j for j in range(1, rows)]


def grid_cells(canvas: np.ndarray, grid=(4, 4), density: float = 0.1) -> list[GridCell]:
    """Labelled cells (fg fraction > density, strict), numbered 1.. row-major."""
    ch, cw = canvas.shape
    cols, rows = grid
    cell_w, cell_h = cw // cols, ch // rows
    fg = canvas.copy()
    xl, yl = grid_lines(cw, ch, grid)
    fg[:, xl] = False
    fg[yl, :] = False
    cells, number = [], 1
    for r in range(rows):
        for c in range(cols):
            y0, x0 = r * cell_h, c * cell_w
            sub = fg[y0:y0 + cell_h, x0:x0 + cell_w]
            n = int(sub.sum())
            if n > density * cell_w * cell_h:
                ys, xs = np.nonzero(sub)
                cells.append(GridCell(number, r, c, float(xs.mean() + x0), float(ys.mean() + y0), n))
                number += 1
    return cells


def cell_label_of(norm: GridNormalization, cells: list[GridCell], x: float, y: float, grid=(4, 4)) -> int | None:
    """The label of the cell that image point (x, y) maps into, None if that cell is unlabelled."""
    xs, ys = norm.forward(x, y)
    cell_w, cell_h = norm.canvas_w // grid[0], norm.canvas_h // grid[1]
    col, row = int(xs // cell_w), int(ys // cell_h)
    for cell in cells:
        if cell.row == row and cell.col == col:
            return cell.number
    return None


OUTLINE = (255, 235, 0)


def crop_to_canvas(rgb: np.ndarray, norm: GridNormalization) -> np.ndarray:
    """The RGB crop of the mask's bounding box, resized and placed on the canvas as the mask is
    (area / linear interpolation; the margin is black)."""
    crop = np.ascontiguousarray(rgb[norm.top:norm.top + norm.height, norm.left:norm.left + norm.width])
    interp = cv2.INTER_AREA if norm.new_w < norm.width else cv2.INTER_LINEAR
    resized = cv2.resize(crop, (norm.new_w, norm.new_h), interpolation=interp)
    out = np.zeros((norm.canvas_h, norm.canvas_w, 3), np.uint8)
    out[norm.top_left_y:norm.top_left_y + norm.new_h, norm.top_left_x:norm.top_left_x + norm.new_w] = resized
    return out


def grid_prompt_image(canvas: np.ndarray, cells: list[GridCell], grid=(4, 4), font_size: int = 35,
                      rgb_canvas: np.ndarray | None = None) -> np.ndarray:
    """The label-grid image: the part's RGB crop (`rgb_canvas`, from `crop_to_canvas`) with the mask's
    outline, or without it the official viridis mask; gray grid lines, red numbers centred in their cells."""
    ch, cw = canvas.shape
    if rgb_canvas is None:
        img = np.empty((ch, cw, 3), dtype=np.uint8)
        img[:] = BACKGROUND
        img[canvas] = FOREGROUND
    else:
        img = rgb_canvas.astype(np.uint8).copy()
        img[~canvas] = (img[~canvas] * 0.45).astype(np.uint8)      # dim what is not the part
        contours, _ = cv2.findContours(canvas.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(img, contours, -1, (0, 0, 0), 5, cv2.LINE_AA)
        cv2.drawContours(img, contours, -1, OUTLINE, 2, cv2.LINE_AA)
    xl, yl = grid_lines(cw, ch, grid)
    img[:, xl] = GRID_GRAY
    img[yl, :] = GRID_GRAY
    cell_w, cell_h = cw // grid[0], ch // grid[1]
    scale = font_size * 0.72 / 22.0
    for cell in cells:
        text = str(cell.number)
        (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 2)
        cx, cy = cell.col * cell_w + cell_w // 2, cell.row * cell_h + cell_h // 2
        if rgb_canvas is not None:   # a white backing keeps the number readable on any image
            cv2.rectangle(img, (cx - tw // 2 - 5, cy - th // 2 - 5), (cx + tw // 2 + 5, cy + th // 2 + 6),
                          (255, 255, 255), -1)
        cv2.putText(img, text, (cx - tw // 2, cy + th // 2), cv2.FONT_HERSHEY_SIMPLEX, scale,
                    (255, 0, 0), 2, cv2.LINE_AA)
    return img


@dataclass
class GeometricRefinement:
    norm: GridNormalization
    canvas: np.ndarray
    cells: list[GridCell]
    prompt: np.ndarray               # the label-grid image (RGB)
    extracted_label: int | None      # the grid label the extracted point maps into

    def cell(self, number: int) -> GridCell:
        for c in self.cells:
            if c.number == number:
                return c
        raise KeyError(f"no grid label {number}; labels are {[c.number for c in self.cells]}")


def refine_geometric(mask: np.ndarray, point_uv=None, *, depth=None, intrinsics: Intrinsics | None = None,
                     T_world_cam=None, grid=(4, 4), density: float = 0.1, target=(640, 640), pad=(40, 30),
                     interpolation: str = "bilinear", rgb: np.ndarray | None = None) -> GeometricRefinement:
    """Build the grid for `mask`, map `point_uv` to its grid label, map every label back and lift it;
    with `rgb` (the frame the mask is on) the prompt shows the part's image under the grid."""
    canvas, norm = normalize_mask(mask, target, pad)
    cells = grid_cells(canvas, grid, density)
    for c in cells:
        u, v = norm.inverse(c.canvas_x, c.canvas_y)
        c.u, c.v = float(u), float(v)
    if depth is not None and intrinsics is not None and cells:
        pts = lift(np.array([(c.u, c.v) for c in cells]), depth, intrinsics, T_world_cam,
                   interpolation=interpolation)
        for c, p in zip(cells, pts):
            c.position = p
    label = None if point_uv is None else cell_label_of(norm, cells, point_uv[0], point_uv[1], grid)
    if rgb is not None and np.asarray(rgb).shape[:2] != np.asarray(mask).shape:
        raise ValueError(f"rgb {np.asarray(rgb).shape[:2]} and mask {np.asarray(mask).shape} differ in size")
    rgb_canvas = None if rgb is None else crop_to_canvas(np.asarray(rgb, np.uint8), norm)
    return GeometricRefinement(norm, canvas, cells, grid_prompt_image(canvas, cells, grid, rgb_canvas=rgb_canvas),
                               label)


# -- positional -------------------------------------------------------------------
def edge_pixels(mask: np.ndarray) -> np.ndarray:
    """(x, y) of mask pixels with a 4-neighbour inside the image outside the mask, N x 2 int.

    Image-border pixels are not edges by themselves (their outside neighbour does not exist).
    """
    m = np.asarray(mask, dtype=bool)
    edge = np.zeros_like(m)
    edge[:, 1:] |= m[:, 1:] & ~m[:, :-1]
    edge[:, :-1] |= m[:, :-1] & ~m[:, 1:]
    edge[1:, :] |= m[1:, :] & ~m[:-1, :]
    edge[:-1, :] |= m[:-1, :] & ~m[1:, :]
    ys, xs = np.nonzero(edge)
    return np.stack([xs, ys], 1)


def most_symmetric_pair(px: np.ndarray, center) -> tuple[int, int] | None:
    """(i, j), i < j, minimising |midpoint(px_i, px_j) − center|; ties keep the first pair."""
    n = len(px)
    if n < 2:
        return None
    px = np.asarray(px, float)
    best, best_d = None, np.inf
    for i in range(n - 1):                     # row by row: O(n) memory, first-minimum order kept
        mid = (px[i] + px[i + 1:]) / 2
        d = np.hypot(mid[:, 0] - center[0], mid[:, 1] - center[1])
        k = int(np.argmin(d))
        if d[k] < best_d:
            best_d, best = d[k], (i, i + 1 + k)
    return best


def kde_peak_height(z: np.ndarray, bw: float = 0.02, n_grid: int = 300, peak_height: float = 0.1) -> float:
    """z-grid value of the highest KDE peak of heights z (see the module docstring)."""
    from scipy.signal import find_peaks
    from scipy.stats import gaussian_kde

    z = np.asarray(z, float)
    if z.size == 1 or np.ptp(z) < 1e-9:
        return float(z[0])
    kde = gaussian_kde(z, bw_method=bw)
    grid = np.linspace(z.min(), z.max(), n_grid)
    dens = kde(grid)
    peaks, props = find_peaks(dens, height=peak_height)
    if peaks.size == 0:
        return float(grid[int(np.argmax(dens))])
    return float(grid[peaks[int(np.argmax(props["peak_heights"]))]])


@dataclass
class PositionalRefinement:
    point: np.ndarray | None         # the refined world point, None when it cannot be found
    method: str
    target_z: float = float("nan")
    pair_px: np.ndarray | None = None
    candidates: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    edge_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


def _fit_circle(xy: np.ndarray) -> tuple[np.ndarray, float]:
    A = np.column_stack([2 * xy, np.ones(len(xy))])
    b = (xy ** 2).sum(1)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    c = sol[:2]
    return c, float(np.sqrt(max(sol[2] + c @ c, 0.0)))


def refine_positional(mask: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics, T_world_cam=None, *,
                      method: str = "faithful", bw: float = 0.02, n_grid: int = 300, peak_height: float = 0.1,
                      band: float = 0.01, top: float = 0.02, top_band: float = 0.01, top_rank: int = 10,
                      inset: int | None = None,
                      up=(0.0, 0.0, 1.0)) -> PositionalRefinement:
    """The centre of an opening at rim height from a mask's edge (module docstring)."""
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != np.shape(depth):
        raise ValueError(f"mask shape {mask.shape} differs from depth shape {np.shape(depth)}")
    if inset is None:
        inset = 0 if method == "faithful" else 2
    edge_mask = mask
    if inset > 0:
        eroded = cv2.erode(mask.astype(np.uint8), np.ones((2 * inset + 1, 2 * inset + 1), np.uint8)) > 0
        if eroded.sum() >= 0.2 * mask.sum():
            edge_mask = eroded
    edges = edge_pixels(edge_mask)
    if len(edges) == 0:
        return PositionalRefinement(None, method)
    pts = lift(edges.astype(float), depth, intrinsics, T_world_cam, interpolation="nearest")
    ok = np.isfinite(pts).all(1)
    edges, pts = edges[ok], pts[ok]
    if len(pts) < 2:
        return PositionalRefinement(None, method, edge_points=pts)
    upv = np.asarray(up, float) / np.linalg.norm(up)
    z = pts @ upv
    if method == "faithful":
        tz = kde_peak_height(z, bw, n_grid, peak_height)
        sel = np.abs(z - tz) < band
        if not sel.any():
            sel = np.zeros(len(z), bool)
            sel[np.argsort(np.abs(z - tz))[:2]] = True
        idx = np.nonzero(sel)[0]
        idx = idx[z[idx] >= z[idx].max() - top]
        ys, xs = np.nonzero(mask)
        center = (int(xs.mean()), int(ys.mean()))
        pair = most_symmetric_pair(edges[idx], center)
        if pair is None:
            return PositionalRefinement(None, method, tz, candidates=pts[idx], edge_points=pts)
        i, j = idx[pair[0]], idx[pair[1]]
        return PositionalRefinement((pts[i] + pts[j]) / 2, method, tz, edges[[i, j]], pts[idx], pts)
    if method == "circle":
        zs = np.sort(z)[::-1]
        zt = zs[min(top_rank, len(zs)) - 1]
        idx = np.nonzero(z >= zt - top_band)[0]
        if len(idx) < 3:
            return PositionalRefinement(None, method, float(zt), candidates=pts[idx], edge_points=pts)
        # horizontal coordinates in a frame orthogonal to up
        ref = np.array([1.0, 0, 0]) if abs(upv[0]) < 0.9 else np.array([0, 1.0, 0])
        e1 = np.cross(upv, ref)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(upv, e1)
        xy = np.column_stack([pts[idx] @ e1, pts[idx] @ e2])
        c, r = _fit_circle(xy)
        res = np.abs(np.hypot(*(xy - c).T) - r)
        mad = np.median(res) + 1e-6
        keep = res <= 3 * mad * 1.4826 + 1e-4
        if keep.sum() >= 3:
            c, r = _fit_circle(xy[keep])
            idx = idx[keep]
        h = float(np.percentile(z[idx], 90))
        point = c[0] * e1 + c[1] * e2 + h * upv
        return PositionalRefinement(point, method, float(zt), None, pts[idx], pts)
    raise ValueError(f"method {method!r}: expected 'faithful' or 'circle'")


def refine_hole(mask: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics, T_world_cam=None, *,
                top_rank: int = 10, top_band: float = 0.01, below: float = 0.015, min_px: int = 12,
                up=(0.0, 0.0, 1.0)) -> PositionalRefinement:
    """The centre of a hole through a part's flat top (a rack's hole), an extension of positional
    refinement (the paper's targets are rims): the rim finds a container's centre, but a plate
    with several holes has no rim per hole (the circle over the whole rack was 7-10 mm off its
    middle hole, measured on the simulator's rack, seeds 0-3).

    1. Top height h: the median of the lifted mask points within 2 `top_band` under the
       `top_rank`-th highest (the circle variant's top, robust to depth noise above the plate);
       points within `top_band` of h are the top.
    2. The top's outline in the image (its pixels, closed and filled); pixels inside it whose
       depth sees more than `below` under h look through a hole.
    3. Holes are the connected groups of such pixels (at least `min_px`); each pixel's camera
       ray meets the plane z = h, and the hole's centre is the mean of those points (the hole's
       opening, up to the part its wall hides). The hole nearest the top's centroid is returned.
    """
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != np.shape(depth):
        raise ValueError(f"mask shape {mask.shape} differs from depth shape {np.shape(depth)}")
    T = np.eye(4) if T_world_cam is None else np.asarray(T_world_cam, dtype=float)
    upv = np.asarray(up, float) / np.linalg.norm(up)
    P = backproject(np.asarray(depth, dtype=np.float32), intrinsics, T)
    z = P @ upv
    zm = np.where(mask & np.isfinite(z), z, np.nan)
    vals = np.sort(zm[np.isfinite(zm)])[::-1]
    if len(vals) < top_rank:
        return PositionalRefinement(None, "hole")
    h0 = float(vals[top_rank - 1])
    h = float(np.median(vals[vals >= h0 - 2 * top_band]))     # the plate, not noise above it
    top = mask & (np.abs(np.nan_to_num(z, nan=-1e9) - h) <= top_band)
    if top.sum() < min_px:
        return PositionalRefinement(None, "hole", h)
    outline = cv2.morphologyEx(top.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    contours, _ = cv2.findContours(outline, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    filled = np.zeros_like(outline)
    cv2.drawContours(filled, contours, -1, 1, thickness=cv2.FILLED)
    deep = (filled > 0) & ~top & (np.nan_to_num(z, nan=np.inf) < h - below)
    n, comp = cv2.connectedComponents(deep.astype(np.uint8))
    ys, xs = np.nonzero(top)
    centre_uv = np.array([xs.mean(), ys.mean()])
    K = np.array([[intrinsics.fx, 0, intrinsics.cx], [0, intrinsics.fy, intrinsics.cy], [0, 0, 1.0]])
    R, t = T[:3, :3], T[:3, 3]
    best, best_d = None, np.inf
    for k in range(1, n):
        vs, us = np.nonzero(comp == k)
        if len(us) < min_px:
            continue
        rays = (R @ np.linalg.solve(K, np.stack([us, vs, np.ones_like(us)]).astype(float))).T
        denom = rays @ upv
        ok = np.abs(denom) > 1e-9
        s = (h - t @ upv) / denom[ok]
        pts = t + rays[ok] * s[:, None]
        d = float(np.hypot(us.mean() - centre_uv[0], vs.mean() - centre_uv[1]))
        if d < best_d:
            best, best_d = pts.mean(axis=0), d
    return PositionalRefinement(best, "hole", h)
