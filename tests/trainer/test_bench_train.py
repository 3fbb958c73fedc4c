"""The train benchmark's own logic: which runs, with which settings."""

from resem3d.bench.train import plan, run_params


def test_plan_runs_ablations_only_at_one_percent():
    p = plan(["supervised", "semi", "semi-no-tscs", "semi-no-qdw"], [0.01, 0.1])
    assert p == [(0.01, "supervised"), (0.01, "semi"), (0.01, "semi-no-tscs"), (0.01, "semi-no-qdw"),
                 (0.1, "supervised"), (0.1, "semi")]


def test_run_params_switch_one_part_each():
    base = {"epochs": 3}
    assert run_params("supervised", 0.1, base) == {"epochs": 3, "label_fraction": 0.1, "method": "supervised"}
    assert run_params("semi-no-tscs", 0.01, base)["tscs"] is False
    q = run_params("semi-no-qdw", 0.01, base)
    assert q["qdw"] is False and q["method"] == "semi" and "tscs" not in q


def test_a_waiting_semi_run_fails_when_its_supervised_run_ended_without_a_burn_in(tmp_path):
    import pytest

    from resem3d.bench.train import _run_one

    sup = tmp_path / "supervised_0.01"
    sup.mkdir()
    (sup / "metrics.json").write_text("{}")  # the supervised run is over, and wrote no burn_in.pt
    job = ("semi@0.01", {"method": "semi"}, str(tmp_path / "semi"),
           (str(sup / "checkpoints" / "burn_in.pt"), str(sup)))
    with pytest.raises(RuntimeError, match="without writing"):
        _run_one(job)
