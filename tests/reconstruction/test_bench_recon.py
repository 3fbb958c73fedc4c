"""resem3d bench recon: its own logic (parsing, pooling, the fit) and one tiny real run."""

import json

import numpy as np
import pytest

from resem3d.bench import recon
from resem3d.simulator import vulkan


def test_parse_ints():
    assert recon.parse_ints("0-3,7") == [0, 1, 2, 3, 7]
    assert recon.parse_ints("1,3,5") == [1, 3, 5]
    with pytest.raises(ValueError):
        recon.parse_ints("5-2")
    with pytest.raises(ValueError):
        recon.parse_ints(",")


def test_aggregate_pools_objects_and_averages_scenes():
    rows = [dict(collision=1.0, pair_collision_rate=0.5, stability_rate=0.5, drift=0.1, linear_velocity=0.2,
                 angular_velocity=1.0, chamfer_m=0.01, fscore=0.8, b_iou=0.4, tree_accuracy=1.0, seconds=2.0,
                 n_movable=2),
            dict(collision=0.0, pair_collision_rate=0.0, stability_rate=1.0, drift=0.0, linear_velocity=0.0,
                 angular_velocity=0.0, chamfer_m=0.03, fscore=1.0, b_iou=0.6, tree_accuracy=0.5, seconds=4.0,
                 n_movable=6)]
    f = recon.aggregate(rows)
    assert f["collision_rate"] == 0.5 and f["pair_collision_rate"] == 0.25
    assert f["stability_rate"] == pytest.approx((0.5 * 2 + 1.0 * 6) / 8)      # pooled over objects
    assert f["drift_m"] == pytest.approx(0.2 / 8)
    assert f["chamfer_m"] == pytest.approx(0.02) and f["b_iou"] == pytest.approx(0.5)
    assert f["seconds_p50"] == 3.0 and f["objects"] == 8 and f["scenes"] == 2


def test_linear_fit():
    fit = recon.linear_fit([1, 3, 5, 10], [2 + 3 * n for n in (1, 3, 5, 10)])
    assert fit["intercept_s"] == pytest.approx(2) and fit["seconds_per_object"] == pytest.approx(3)
    assert fit["r2"] == pytest.approx(1.0)
    assert recon.linear_fit([3, 3], [1, 2]) is None


@pytest.mark.skipif(vulkan.find_icd() is None, reason="no software Vulkan (scripts/setup_vulkan.sh)")
def test_tiny_run_writes_every_figure(tmp_path, capsys):
    out = tmp_path / "recon.json"
    rc = recon.main(["--objects", "3", "--seeds", "0", "--width", "160", "--height", "120", "--population", "8",
                     "--iterations", "1", "--episodes", "1", "--executor", "inline", "--out", str(out)])
    assert rc == 0
    res = json.loads(out.read_text())
    assert res["bench"] == "recon" and res["params"]["population"] == 8 and res["params"]["noise"] is True
    for m in recon.METHODS:
        f = res[m]
        for k in ("collision_rate", "stability_rate", "drift_m", "linear_velocity", "angular_velocity",
                  "chamfer_m", "fscore", "b_iou"):
            assert f[k] is not None and np.isfinite(f[k]), (m, k)
        assert 0 <= f["b_iou"] <= 1 and f["chamfer_m"] < 0.1 and f["by_objects"]["3"]["scenes"] == 1
        # 3 objects: the container on the support, one inside it, one stacked on that (at 160x120 the
        # pipeline's 80-pixel mask minimum may drop the small ones: None = no matched object there)
        by_place = f["b_iou_by_place"]
        assert set(by_place) == {"floor", "stacked", "inside"} and 0 < by_place["floor"] <= 1
        assert all(v is None or 0 <= v <= 1 for v in by_place.values())
    assert set(res["seconds_by_objects"]) == {"3"} and res["seconds_per_scene_p50"] > 0
    assert "ground_truth" in res and "raw" in capsys.readouterr().out


def test_objects_per_gt_object_shows_over_splitting():
    base = dict(collision=0.0, pair_collision_rate=0.0, stability_rate=1.0, drift=0.0, linear_velocity=0.0,
                angular_velocity=0.0, chamfer_m=0.01, fscore=1.0, b_iou=0.5, tree_accuracy=1.0, seconds=1.0)
    rows = [base | dict(n_movable=6, n=3, n_objects_rec=6), base | dict(n_movable=5, n=5, n_objects_rec=5)]
    assert recon.aggregate(rows)["objects_per_gt_object"] == pytest.approx(11 / 8)
    assert recon.aggregate([base | dict(n_movable=1)])["objects_per_gt_object"] is None
