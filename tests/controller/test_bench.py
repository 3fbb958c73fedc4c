import json

from resem3d.bench import mppi


def test_bench_writes_the_named_figures(tmp_path, capsys):
    out = tmp_path / "mppi.json"
    assert mppi.main(["--targets", "1", "--samples", "32", "--horizon", "8", "--max-steps", "5",
                      "--no-official", "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    for key in ("bench", "commit", "date", "params", "step_ms_p50", "step_ms_p99", "baseline_step_ms_p50",
                "speedup", "reach_success_rate", "reach_steps_p50"):
        assert key in data, key
    assert data["bench"] == "mppi" and data["params"]["samples"] == 32
    assert data["steps_measured"] >= 1 and data["step_ms_p50"] > 0
    assert data["speedup"] == data["baseline_step_ms_p50"] / data["step_ms_p50"]
    assert "step_ms_p50" in capsys.readouterr().out
