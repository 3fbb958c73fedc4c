"""The task-suite benchmark's own logic: arguments, a crashed episode's record, the summary."""

import json
import subprocess

import pytest

from resem3d.bench import tasks


def test_unknown_task_is_refused(capsys):
    with pytest.raises(SystemExit):
        tasks.main(["--tasks", "make_coffee"])
    assert "unknown task(s) ['make_coffee']" in capsys.readouterr().err


def test_an_episode_that_prints_no_result_is_recorded_as_crashed(monkeypatch):
    def fake_run(cmd, **kw):
        return subprocess.CompletedProcess(cmd, 1, stdout="starting\n", stderr="Traceback ...\nValueError: boom\n")

    monkeypatch.setattr(tasks.subprocess, "run", fake_run)
    r = tasks.run_one("mug_to_plate", 3, "static", 10.0)
    assert r["state"] == "CRASHED" and not r["success"] and "boom" in r["message"] and r["seed"] == 3


def test_summary_counts_successes_per_task(monkeypatch, tmp_path):
    results = iter([{"task": "mug_to_plate", "seed": 0, "success": True, "state": "SUCCEEDED", "wall_s": 20.0,
                     "sim_time": 13.0, "attempts": 8},
                    {"task": "mug_to_plate", "seed": 1, "success": False, "state": "FAILED", "wall_s": 50.0,
                     "sim_time": 44.0, "attempts": 17}])
    monkeypatch.setattr(tasks, "run_one", lambda *a: next(results))
    out = tmp_path / "tasks.json"
    assert tasks.main(["--tasks", "mug_to_plate", "--seeds", "0,1", "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["per_task"]["mug_to_plate"]["successes"] == 1 and data["episodes"] == 2
    assert data["success_rate"] == 0.5 and data["per_task"]["mug_to_plate"]["wall_s_p50"] == 35.0
