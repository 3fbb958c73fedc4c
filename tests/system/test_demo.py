"""The main job end to end: every service as its own process, talking over Zenoh."""

import subprocess
import sys

import pytest


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_demo_task_through_the_whole_stack(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "resem3d.cli", "demo", "--tasks", "mug_to_plate", "--timeout", "400"],
                          capture_output=True, text=True, timeout=800, cwd=tmp_path,
                          env={**__import__("os").environ, "RESEM3D_RUNS_DIR": str(tmp_path / "runs")})
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "demo succeeded" in proc.stdout
    assert "mug_to_plate          SUCCEEDED  pass" in proc.stdout
    logs = list((tmp_path / "runs").glob("*/logs/*.log"))
    assert {p.stem for p in logs} >= {"router", "simulator", "perception", "controller", "reasoner"}
