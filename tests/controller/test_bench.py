import json

from resem3d.bench import mppi


def test_bench_writes_the_named_figures(tmp_path, capsys):
    out = tmp_path / "mppi.json"
    assert mppi.main(["--targets", "1", "--samples", "32", "--horizon", "8", "--max-steps", "5",
                      "--no-official", "--collision-targets", "1", "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    for key in ("bench", "commit", "date", "params", "step_ms_p50", "step_ms_p99", "baseline_step_ms_p50",
                "speedup", "reach_success_rate", "reach_steps_p50"):
        assert key in data, key
    assert data["bench"] == "mppi" and data["params"]["samples"] == 32
    assert data["steps_measured"] >= 1 and data["step_ms_p50"] > 0
    assert data["speedup"] == data["baseline_step_ms_p50"] / data["step_ms_p50"]
    c = data["collision"]
    for key in ("step_ms_p50", "no_collision_step_ms_p50", "ratio", "baseline_step_ms_p50", "speedup",
                "reach_success_rate", "collision_free_rate", "clearance_m_p50"):
        assert key in c, key
    assert c["ratio"] == c["step_ms_p50"] / c["no_collision_step_ms_p50"] and c["episodes"] == 1
    assert 0 <= c["collision_free_rate"] <= 1 and c["field_points_p50"] > 0
    assert "collision.ratio" in capsys.readouterr().out
