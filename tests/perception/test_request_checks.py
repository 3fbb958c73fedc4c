"""perception/* requests out of range are refused before any work (check_request)."""

import math

import pytest

from resem3d.perception.service import MAX_TRACK_POINTS, PerceptionError, check_request
from resem3d.proto import perception_pb2
from resem3d.replies import error_kind, error_text


def track(**point):
    req = perception_pb2.TrackRequest(task_id="t")
    p = req.points.add(id="mug/handle")
    for k, v in point.items():
        if k in ("x", "y", "z"):
            setattr(p.position, k, v)
        else:
            setattr(p, k, v)
    return req


def test_track_and_refine_requests_are_checked():
    check_request(track(x=0.4, y=0.1, z=0.05, pixel_u=10.0, pixel_v=20.0, confidence=1.0))
    for bad in (track(x=math.nan), track(z=math.inf), track(pixel_u=math.nan), track(confidence=math.inf),
                track(x=1e6), track(id="x" * 500)):
        with pytest.raises(PerceptionError):
            check_request(bad)
    many = perception_pb2.TrackRequest(task_id="t")
    for i in range(MAX_TRACK_POINTS + 1):
        many.points.add(id=f"p{i}")
    with pytest.raises(PerceptionError, match="at most"):
        check_request(many)
    check_request(perception_pb2.RefineRequest(label=1, method="circle"))
    with pytest.raises(PerceptionError, match="method"):
        check_request(perception_pb2.RefineRequest(label=1, method="magic"))
    with pytest.raises(PerceptionError):
        check_request(perception_pb2.RefineRequest(label=1, grid_labels=list(range(5000))))
    check_request(perception_pb2.ExtractRequest())


def test_one_error_shape():
    assert error_kind(error_text("bad_request", "no label 3")) == "bad_request"
    assert error_kind("ValueError: x") == ""
    with pytest.raises(ValueError):
        error_text("oops", "x")
