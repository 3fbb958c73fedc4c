"""TrainParams, augmentation, EMA, training with resume, evaluation, prediction, torchrun."""

import dataclasses
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from resem3d.config import ConfigError
from resem3d.trainer.model import ModelConfig, RefSegModel
from resem3d.trainer.train import TrainParams, _ema, augment, evaluate, load_checkpoint, train


def test_params_validation_and_unknown_keys():
    with pytest.raises(ConfigError, match="method"):
        TrainParams(method="fancy")
    with pytest.raises(ConfigError, match="backbone"):
        TrainParams(backbone="voxels")
    with pytest.raises(ConfigError, match="label_fraction"):
        TrainParams(label_fraction=0.0)
    with pytest.raises(ConfigError, match="epochs"):
        TrainParams(epochs=0)
    with pytest.raises(ConfigError, match="dataset"):
        TrainParams(dataset="/no/such/folder")
    with pytest.raises(ConfigError, match=r"\['bogus', 'lr_typo'\]"):
        TrainParams.from_dict({"bogus": 1, "lr_typo": 2, "epochs": 3})
    p = TrainParams.from_dict({"epochs": "60", "qdw": "false"})  # > the burn-in (50)
    assert p.epochs == 60 and p.qdw is False
    with pytest.raises(TypeError):
        TrainParams(0.01)  # keyword-only


def test_strong_view_keeps_points_aligned_with_labels():
    p = TrainParams(strong_drop=0.25, strong_rot_deg=0, strong_scale=0, strong_jitter=0)
    xyz = torch.arange(2 * 8 * 3, dtype=torch.float32).reshape(2, 8, 3)
    rgb = torch.rand(2, 8, 3)
    x, c, keep = augment(xyz, rgb, p, "strong", torch.Generator().manual_seed(0))
    assert keep.shape == (2, 6)
    # with no rotation/scale/jitter the kept points are exactly the indexed input points
    assert torch.allclose(x, torch.gather(xyz, 1, keep.unsqueeze(-1).expand(-1, -1, 3)), atol=1e-5)
    wx, _, wkeep = augment(xyz, rgb, TrainParams(weak_rot_deg=90, weak_scale=0, weak_jitter=0), "weak",
                           torch.Generator().manual_seed(0))
    assert wkeep is None and wx.shape == xyz.shape
    # a rotation about z keeps heights and distances to the vertical axis through the centre
    assert torch.allclose(wx[..., 2], xyz[..., 2])
    cen = xyz[..., :2].mean(1, keepdim=True)
    assert torch.allclose((wx[..., :2] - cen).norm(dim=-1), (xyz[..., :2] - cen).norm(dim=-1), atol=1e-4)


def test_ema_by_hand():
    torch.manual_seed(0)
    cfg = ModelConfig(d_model=16, centers1=8, centers2=4, knn=4, fusion_layers=1, heads=4)
    t, s = RefSegModel(cfg), RefSegModel(cfg)
    pt0 = next(t.parameters()).detach().clone()
    ps0 = next(s.parameters()).detach().clone()
    _ema(t, s, 0.9)
    assert torch.allclose(next(t.parameters()), 0.9 * pt0 + 0.1 * ps0)


def test_model_covers_query_points():
    torch.manual_seed(0)
    m = RefSegModel(ModelConfig(d_model=16, centers1=8, centers2=4, knn=4, fusion_layers=1, heads=4))
    xyz, rgb = torch.rand(2, 32, 3), torch.rand(2, 32, 3)
    words, wmask = torch.randn(2, 5, 384), torch.ones(2, 5, dtype=torch.bool)
    wmask[1, 3:] = False
    out = m(xyz, rgb, words, wmask)
    assert out.shape == (2, 32)
    q = m(xyz, rgb, words, wmask, torch.rand(2, 100, 3), torch.rand(2, 100, 3))
    assert q.shape == (2, 100) and torch.isfinite(q).all()
    # querying the backbone points themselves gives the backbone's own logits
    assert torch.allclose(m(xyz, rgb, words, wmask, xyz, rgb), out, atol=1e-5)
    out.sum().backward()
    assert all(p.grad is not None for p in m.parameters())


class Stop(Exception):
    pass


def _weights(path):
    ck = load_checkpoint(path)
    return ck["student"], ck["teacher"], ck["history"]


@pytest.mark.parametrize("backbone", ["points", "superpoints"])
def test_resume_after_kill_gives_the_same_trajectory(tiny_params, tmp_path, backbone):
    p = tiny_params(backbone=backbone)
    seen = []
    straight = train(p, tmp_path / "a", progress=lambda stage, f, **d: seen.append((stage, f, d)))
    assert {s for s, _, _ in seen} >= {"load", "train", "epoch", "test"}
    epochs = [d for s, _, d in seen if s == "epoch"]
    assert [e["epoch"] for e in epochs] == [0, 1] and all("loss" in e and "miou" in e for e in epochs)
    assert (tmp_path / "a" / "checkpoints" / "best.pt").is_file()
    assert json.loads((tmp_path / "a" / "metrics.json").read_text())["test"]["overall"]["n"] > 0

    def stop_after_first_epoch(stage, f, **d):
        if stage == "epoch" and d["epoch"] == 0:
            raise Stop()

    with pytest.raises(Stop):  # the callback's exception propagates (job cancellation)
        train(p, tmp_path / "b", progress=stop_after_first_epoch)
    assert load_checkpoint(tmp_path / "b" / "checkpoints" / "last.pt")["epoch"] == 0
    resumed = train(p, tmp_path / "b")
    sa, ta, ha = _weights(tmp_path / "a" / "checkpoints" / "last.pt")
    sb, tb, hb = _weights(tmp_path / "b" / "checkpoints" / "last.pt")
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k
    for k in ta:
        assert torch.equal(ta[k], tb[k]), k
    strip = lambda h: [{k: v for k, v in e.items() if k != "epoch_s"} for e in h]
    assert strip(ha) == strip(hb)
    assert straight["test"] == resumed["test"]
    with pytest.raises(ValueError, match="other parameters"):
        train(tiny_params(lr=1e-2, backbone=backbone), tmp_path / "b")


def test_tscs_promotes_consistent_samples(tiny_params):
    from resem3d.trainer.data import load_dataset
    from resem3d.trainer.text import TextFeatures
    from resem3d.trainer.train import _tscs

    p = tiny_params(tscs_pool=3, tscs_threshold=0.95, backbone="points")  # every point positive under a bias
    ds = load_dataset(p.dataset_root(), "train")
    text = TextFeatures.build([s.description for s in ds.samples], p.cache_root() / "text")
    torch.manual_seed(0)
    student, teacher = RefSegModel(p.model_config()), RefSegModel(p.model_config())
    for m, bias in ((student, 50.0), (teacher, 50.0)):
        m.bias.data.fill_(bias)  # every point positive in both: IoU 1 > 0.95
    new, ious = _tscs(student, teacher, ds, [0, 1, 2, 3], p, text, torch.device("cpu"), 0, 0)
    assert len(ious) == 3 and all(v == pytest.approx(1.0) for v in ious)
    assert len(new) == 3 and all(m.all() and m.shape == (len(ds.scenes[ds.samples[i].scene_id].xyz),)
                                 for i, m in new.items())
    student.bias.data.fill_(-50.0)  # student predicts nothing: IoU 0, nobody joins
    new, ious = _tscs(student, teacher, ds, [0, 1, 2, 3], p, text, torch.device("cpu"), 0, 0)
    assert new == {} and all(v == 0.0 for v in ious)
    # an unsure student (σ = 0.5 everywhere) agrees in its hard mask, not in its probabilities
    student.bias.data.fill_(0.0)
    for param in student.parameters():
        if param is not student.bias:
            param.data.zero_()
    new, ious = _tscs(student, teacher, ds, [0, 1, 2, 3], p, text, torch.device("cpu"), 0, 0)
    assert len(new) == 3 and all(v == pytest.approx(1.0) for v in ious)
    soft = dataclasses.replace(p, tscs_consistency="soft")
    new, ious = _tscs(student, teacher, ds, [0, 1, 2, 3], soft, text, torch.device("cpu"), 0, 0)
    assert new == {} and all(v == pytest.approx(0.5, abs=1e-3) for v in ious)


@pytest.mark.parametrize("backbone", ["points", "superpoints"])
def test_evaluate_and_predict(tiny_params, tmp_path, backbone):
    p = tiny_params(method="supervised", epochs=1, backbone=backbone)
    train(p, tmp_path)
    ck = tmp_path / "checkpoints" / "best.pt"
    rep = evaluate(ck, "synthetic", "val")
    assert set(rep) >= {"overall", "unique", "multiple"} and rep["overall"]["n"] > 0
    assert 0.0 <= rep["overall"]["miou"] <= 1.0

    from resem3d.trainer.predict import Predictor

    pred = Predictor(ck)
    rng = np.random.default_rng(0)
    pts, cols = rng.uniform(-2, 2, (500, 3)), rng.uniform(0, 1, (500, 3))
    mask = pred.predict(pts, cols, "the red chair")
    assert mask.dtype == bool and mask.shape == (500,)
    assert np.array_equal(mask, pred.predict(pts, cols, "the red chair"))  # repeatable
    assert pred.predict(pts, None, "the box").shape == (500,)
    # more points than head points: each point carries the logit of its nearest head point
    small = Predictor(ck, head_points=128)
    lg = small.logits(pts, cols, "the red chair")
    assert lg.shape == (500,) and np.isfinite(lg).all() and len(np.unique(lg)) <= 128
    bad = pts.copy()
    bad[3, 1] = np.nan
    for args, msg in [((pts, cols, "  "), "expression"), ((bad, cols, "x"), "NaN"),
                      ((pts[:, :2], None, "x"), "shape"), ((pts[:10], None, "x"), "too few"),
                      ((pts, cols * 255, "x"), r"\[0, 1\]"), ((pts, cols[:3], "x"), "colors")]:
        with pytest.raises(ValueError, match=msg):
            pred.predict(*args)


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_torchrun_two_processes(tiny_params, tmp_path):
    p = tiny_params(epochs=2)
    torchrun = Path(sys.executable).with_name("torchrun")
    cmd = [str(torchrun), "--nproc_per_node=2", "--master_addr=127.0.0.1", f"--master_port={_free_port()}",
           "-m", "resem3d.trainer.train", "--params", json.dumps(p.to_dict()), "--out", str(tmp_path)]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["world_size"] == 2 and m["test"]["overall"]["n"] > 0
    assert [e["epoch"] for e in m["history"]] == [0, 1]


def test_logit_keeps_a_direct_colour_path_when_the_context_head_collapses():
    # The contextual bilinear head alone collapsed to a constant logit within ~20 steps (std 0.14 ->
    # 0.008) and stayed there: the 10 % benchmark run never predicted a positive point (0.0 mIoU).
    # The direct path (pooled expression · the point's own xyz/rgb features) keeps the logit a
    # function of each point's colour in that state, with a gradient to leave it.
    torch.manual_seed(0)
    m = RefSegModel(ModelConfig(d_model=16, centers1=8, centers2=4, knn=4, fusion_layers=1, heads=4))
    with torch.no_grad():
        m.head[-1].weight.zero_()
        m.head[-1].bias.zero_()  # the collapsed state: the contextual product is 0 for every point
    xyz, rgb = torch.rand(1, 32, 3), torch.rand(1, 32, 3)
    words, wmask = torch.randn(1, 5, 384), torch.ones(1, 5, dtype=torch.bool)
    qx = torch.tensor([[[0.5, 0.5, 0.5], [0.5, 0.5, 0.5]]])
    qc = torch.tensor([[[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]])  # the same place, red vs blue
    out = m(xyz, rgb, words, wmask, qx, qc)
    assert abs(float(out[0, 0].detach() - out[0, 1].detach())) > 1e-4
    (out[0, 0] - out[0, 1]).backward()
    assert float(sum(p.grad.abs().sum() for p in m.direct_q.parameters())) > 0


def test_eval_model_teacher_validates_tests_and_predicts_with_the_teacher(tiny_params, tmp_path):
    from resem3d.trainer.predict import Predictor
    from resem3d.trainer.train import _eval_weights, model_from_checkpoint

    p = tiny_params(epochs=3, eval_model="teacher", eval_teacher=True, pseudo_conf=0.8)
    r = train(p, tmp_path)
    h = r["history"]
    assert [e["eval_model"] for e in h] == ["student", "teacher", "teacher"]  # no teacher during burn-in
    assert all("student_miou" in e for e in h[1:])
    semi = [e for e in h if e["phase"] == "semi"]
    assert all(0.0 <= e["confident_frac"] <= 1.0 and 0.0 <= e["pseudo_gt_iou"] <= 1.0 for e in semi)
    last = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert _eval_weights(last) == "teacher"
    # the teacher differs from the student, and the predictor loads the teacher unless told otherwise
    t, s = model_from_checkpoint(last, "teacher"), model_from_checkpoint(last, "student")
    assert any(not torch.equal(a, b) for a, b in zip(t.state_dict().values(), s.state_dict().values()))
    pred = Predictor(tmp_path / "checkpoints" / "last.pt")
    assert all(torch.equal(a, b) for a, b in zip(pred.model.state_dict().values(), t.state_dict().values()))
    pred_s = Predictor(tmp_path / "checkpoints" / "last.pt", weights="student")
    assert all(torch.equal(a, b) for a, b in zip(pred_s.model.state_dict().values(), s.state_dict().values()))
    # a student-evaluated run keeps the student
    assert _eval_weights({**last, "params": {**last["params"], "eval_model": "student"}}) == "student"
    with pytest.raises(ConfigError, match="eval_model"):
        tiny_params(eval_model="ema")
    with pytest.raises(ConfigError, match="pseudo_conf"):
        tiny_params(pseudo_conf=0.3)
