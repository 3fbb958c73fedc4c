"""`resem3d bench brake --kills 2`: one kill -9 of each controller variant, mid-task, full stack.

The benchmark's figures are its JSON's (`benchmarks/results/brake.json`); this test holds what
proves the behaviour: each kill is measured, the arm stopped (below 0.01 rad/s) within 0.2 s of
simulated time (a brake at all: liveliness or the 0.13 s command deadline), the reasoner reported
the loss, and the process's exit was timed.
"""

from __future__ import annotations

import json

import pytest

pytest.importorskip("sapien")
pytest.importorskip("torch")

from resem3d.bench import brake  # noqa: E402

pytestmark = pytest.mark.slow


@pytest.mark.timeout(900)
def test_one_kill_of_each_variant(tmp_path, capsys):
    out = tmp_path / "brake.json"
    assert brake.main(["--kills", "2", "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    print(capsys.readouterr().out)
    assert [k["variant"] for k in r["kills"]] == ["lease", "no_lease"], r["kills"]
    for k in r["kills"]:
        assert k["brake_sim_s"] <= 0.2 + 1e-6, k
        assert k["lost_s"] is not None and k["lost_s"] <= 2.0, k
        assert 0 < k["exit_ms"] < 30_000, k
    assert r["lease"]["kills"] == r["no_lease"]["kills"] == 1
    assert r["kills"][0].get("renewals", 0) > 0 and r["kills"][1].get("renewals", 0) == 0, r["kills"]
