"""The files a reconstruction job takes, decoded and checked before the job is queued.

| field | what | format |
|---|---|---|
| ``rgb`` | the colour image (required) | PNG or JPEG, 8-bit, 3 channels (or grey / RGBA, converted) |
| ``depth`` | z-depth, same size as ``rgb`` | 16-bit PNG in millimetres (0 = no depth), as `resem3d sim --save` writes, or ``.npy`` float metres |
| ``intrinsics`` | pinhole intrinsics | JSON ``{"fx", "fy", "cx", "cy"}``, optional ``width``/``height`` (must match the image) and ``camera_pose`` (4x4 camera-to-world, OpenCV axes) |
| ``labels`` | instance ids (for ``segmenter = "ground_truth"``) | 8/16-bit PNG or ``.npy`` ints, same size, 0 = background |
| ``options`` | a JSON object of `ReconOptions` | form field or file |

Each problem is a ValueError whose message names the field and what is wrong;
the API turns it into a 422 and queues nothing.
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np

FIELDS = ("rgb", "depth", "intrinsics", "labels", "options")
MAX_PIXELS = 4096 * 4096


def _decode_png_like(data: bytes, field: str, flags: int) -> np.ndarray:
    import cv2

    if not data:
        raise ValueError(f"{field} is empty")
    image = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if image is None:
        raise ValueError(f"{field} is not a readable image (expected PNG or JPEG)")
    return image


def _looks_like_npy(data: bytes) -> bool:
    return data[:6] == b"\x93NUMPY"


def _load_npy(data: bytes, field: str) -> np.ndarray:
    try:
        return np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise ValueError(f"{field} is not a readable .npy array: {exc}") from None


def decode_rgb(data: bytes) -> np.ndarray:
    import cv2

    image = _decode_png_like(data, "rgb", cv2.IMREAD_UNCHANGED)
    if image.dtype != np.uint8:
        raise ValueError(f"rgb must be 8-bit per channel, got {image.dtype}")
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    elif image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
    else:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    h, w = image.shape[:2]
    if h * w > MAX_PIXELS:
        raise ValueError(f"rgb is {w}x{h}: more than {MAX_PIXELS} pixels")
    if h < 8 or w < 8:
        raise ValueError(f"rgb is {w}x{h}: too small (at least 8x8)")
    return np.ascontiguousarray(image)


def decode_depth(data: bytes) -> np.ndarray:
    """Depth in metres, float32, 0 where there is none."""
    import cv2

    if _looks_like_npy(data):
        depth = _load_npy(data, "depth")
        if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.number):
            raise ValueError(f"depth .npy must be a 2-D array of numbers (metres), got {depth.dtype} {depth.shape}")
        depth = depth.astype(np.float32)
        depth[~np.isfinite(depth) | (depth < 0)] = 0.0
        return depth
    image = _decode_png_like(data, "depth", cv2.IMREAD_ANYDEPTH)
    if image.ndim != 2 or image.dtype != np.uint16:
        raise ValueError(f"depth PNG must be single-channel 16-bit (millimetres), got {image.dtype} "
                         f"with {1 if image.ndim == 2 else image.shape[2]} channel(s)")
    return image.astype(np.float32) / 1000.0


def decode_labels(data: bytes) -> np.ndarray:
    import cv2

    if _looks_like_npy(data):
        labels = _load_npy(data, "labels")
        if labels.ndim != 2 or not np.issubdtype(labels.dtype, np.integer):
            raise ValueError(f"labels .npy must be a 2-D integer array, got {labels.dtype} {labels.shape}")
        return labels.astype(np.int32)
    image = _decode_png_like(data, "labels", cv2.IMREAD_UNCHANGED)
    if image.ndim != 2:
        raise ValueError("labels PNG must be single-channel (one instance id per pixel)")
    return image.astype(np.int32)


def parse_intrinsics(data: bytes | str) -> dict:
    try:
        value = json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"intrinsics is not JSON: {exc}") from None
    if not isinstance(value, dict):
        raise ValueError('intrinsics must be a JSON object such as {"fx": 525, "fy": 525, "cx": 320, "cy": 240}')
    missing = [k for k in ("fx", "fy", "cx", "cy") if k not in value]
    if missing:
        raise ValueError(f"intrinsics lacks {', '.join(missing)} (needs fx, fy, cx, cy in pixels)")
    unknown = sorted(set(value) - {"fx", "fy", "cx", "cy", "width", "height", "camera_pose"})
    if unknown:
        raise ValueError(f"intrinsics has unknown key(s) {unknown}; known: fx, fy, cx, cy, width, height, "
                         "camera_pose")
    out: dict = {}
    for key in ("fx", "fy", "cx", "cy"):
        v = value[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"intrinsics {key} = {v!r} must be a finite number")
        out[key] = float(v)
    if out["fx"] <= 0 or out["fy"] <= 0:
        raise ValueError(f"intrinsics fx = {out['fx']}, fy = {out['fy']} must be > 0")
    for key in ("width", "height"):
        if key in value:
            v = value[key]
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise ValueError(f"intrinsics {key} = {v!r} must be a positive integer")
            out[key] = v
    if "camera_pose" in value:
        try:
            pose = np.asarray(value["camera_pose"], dtype=float)
        except (TypeError, ValueError):
            raise ValueError("intrinsics camera_pose must be a 4x4 list of numbers") from None
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            raise ValueError(f"intrinsics camera_pose must be a finite 4x4 matrix, got shape {pose.shape}")
        rot = pose[:3, :3]
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-3) or not np.allclose(pose[3], [0, 0, 0, 1]):
            raise ValueError("intrinsics camera_pose is not a rigid transform (rotation not orthonormal)")
        out["camera_pose"] = pose.tolist()
    return out


def parse_options(data: bytes | str | None) -> dict:
    if data is None or (isinstance(data, (bytes, str)) and not data.strip()):
        return {}
    try:
        value = json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"options is not JSON: {exc}") from None
    if not isinstance(value, dict):
        raise ValueError('options must be a JSON object such as {"method": "full"}')
    return value


def check_frame(rgb: np.ndarray, depth: np.ndarray | None, intrinsics: dict, labels: np.ndarray | None) -> None:
    h, w = rgb.shape[:2]
    if depth is not None and depth.shape != (h, w):
        raise ValueError(f"depth is {depth.shape[1]}x{depth.shape[0]} but rgb is {w}x{h}: they must match")
    if labels is not None and labels.shape != (h, w):
        raise ValueError(f"labels are {labels.shape[1]}x{labels.shape[0]} but rgb is {w}x{h}: they must match")
    if ("width" in intrinsics and intrinsics["width"] != w) or ("height" in intrinsics and intrinsics["height"] != h):
        raise ValueError(f"intrinsics are for {intrinsics.get('width')}x{intrinsics.get('height')} "
                         f"but rgb is {w}x{h}")
    if depth is not None and not np.any(depth > 0):
        raise ValueError("depth has no valid pixel (all zero)")


def stored_names(files: dict[str, bytes]) -> dict[str, str]:
    """The file name each input is stored under in the job's inputs/ folder."""
    names = {"rgb": "rgb.img", "intrinsics": "intrinsics.json"}
    if "depth" in files:
        names["depth"] = "depth.npy" if _looks_like_npy(files["depth"]) else "depth.png"
    if "labels" in files:
        names["labels"] = "labels.npy" if _looks_like_npy(files["labels"]) else "labels.png"
    return names


def load_folder(folder: Path, names: dict[str, str]):
    """(rgb, depth | None, intrinsics dict, labels | None) from a job's inputs/ folder."""
    folder = Path(folder)
    rgb = decode_rgb((folder / names["rgb"]).read_bytes())
    depth = decode_depth((folder / names["depth"]).read_bytes()) if "depth" in names else None
    intrinsics = parse_intrinsics((folder / names["intrinsics"]).read_bytes())
    labels = decode_labels((folder / names["labels"]).read_bytes()) if "labels" in names else None
    check_frame(rgb, depth, intrinsics, labels)
    return rgb, depth, intrinsics, labels
