"""What every benchmark shares: percentiles, the result header and writing JSON."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import numpy as np

RESULTS_DIR = Path("benchmarks/results")


def git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return out.stdout.strip() + ("-dirty" if dirty else "") if out.returncode == 0 else "unknown"
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"


def percentile(values, q: float) -> float | None:
    values = np.asarray(list(values), dtype=float)
    return float(np.percentile(values, q)) if values.size else None


def result(bench: str, params: dict, figures: dict) -> dict:
    return {"bench": bench, "commit": git_commit(),
            "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "params": params, **figures}


def write(result_: dict, out: str | None) -> Path:
    path = Path(out) if out else RESULTS_DIR / f"{result_['bench']}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result_, indent=2) + "\n")
    return path


def print_table(rows: list[tuple[str, object]]) -> None:
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        text = f"{value:.3f}" if isinstance(value, float) else str(value)
        print(f"{key:<{width}}  {text}")
