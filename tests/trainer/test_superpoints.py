"""Superpoints (the unsupervised over-segmentation) and the superpoint backbone of the model."""

import numpy as np
import pytest
import torch

from resem3d.trainer.model import ModelConfig, RefSegModel
from resem3d.trainer.superpoints import superpoints


def _box(rng, centre, size, n):
    return np.asarray(centre) + (rng.uniform(-0.5, 0.5, (n, 3)) * np.asarray(size))


def _room(rng):
    floor = np.c_[rng.uniform(-2, 2, (1500, 2)), np.zeros(1500)]
    red = _box(rng, (-1.0, 0.0, 0.4), (0.4, 0.4, 0.8), 300)        # standing on the floor (z 0 .. 0.8)
    grey = _box(rng, (1.0, 0.5, 0.3), (0.5, 0.5, 0.5), 300)         # floating: z 0.05 .. 0.55
    xyz = np.concatenate([floor, red, grey])
    rgb = np.concatenate([np.tile([0.63, 0.59, 0.53], (1500, 1)), np.tile([0.8, 0.1, 0.1], (300, 1)),
                          np.tile([0.5, 0.5, 0.5], (300, 1))]) + rng.normal(0, 0.03, (2100, 3))
    label = np.r_[np.zeros(1500, int), np.ones(300, int), np.full(300, 2)]
    return xyz, np.clip(rgb, 0, 1), label


def test_objects_are_their_own_superpoints_and_the_floor_is_tiled():
    xyz, rgb, label = _room(np.random.default_rng(0))
    sp = superpoints(xyz, rgb)
    assert sp.dtype == np.int64 and sp.shape == (len(xyz),)
    assert set(np.unique(sp)) == set(range(sp.max() + 1))          # ids 0..S−1
    for obj in (1, 2):
        ids, counts = np.unique(sp[label == obj], return_counts=True)
        top = ids[counts.argmax()]
        assert counts.max() / (label == obj).sum() > 0.95            # nearly the whole object in one
        assert (label[sp == top] == obj).mean() > 0.97               # and that one is nearly pure
    # the 4 m floor is cut into 1 m tiles: many superpoints, none wider than ~1 m
    floor_ids = np.unique(sp[label == 0])
    assert len(floor_ids) >= 12
    assert all(np.ptp(xyz[(sp == i) & (label == 0), :2], axis=0).max() <= 1.05 for i in floor_ids)


def test_stray_points_join_a_neighbour_and_tiny_clouds_work():
    rng = np.random.default_rng(1)
    xyz, rgb, label = _room(rng)
    rgb[1600] = [0.0, 1.0, 0.0]                                       # one odd-coloured point on the red box
    sp = superpoints(xyz, rgb)
    assert np.sum(sp == sp[1600]) >= 10                              # not a superpoint of its own
    assert superpoints(np.zeros((0, 3)), np.zeros((0, 3))).shape == (0,)
    assert superpoints(np.zeros((1, 3)), np.zeros((1, 3))).tolist() == [0]
    assert len(superpoints(rng.uniform(0, 1, (5, 3)), rng.uniform(0, 1, (5, 3)))) == 5
    # a random cloud has no coherent piece: its superpoints stay few (the model attends over them)
    noise = superpoints(rng.uniform(0, 5, (4096, 3)), rng.uniform(0, 1, (4096, 3)))
    assert noise.shape == (4096,) and noise.max() + 1 <= 1000


def _sp_model():
    torch.manual_seed(0)
    return RefSegModel(ModelConfig(d_model=16, fusion_layers=1, heads=4, backbone="superpoints",
                                   mask_head="cosine"))


def test_a_superpoint_model_gives_every_point_its_superpoints_logit():
    m = _sp_model()
    xyz, rgb = torch.rand(2, 40, 3), torch.rand(2, 40, 3)
    sp = torch.randint(0, 5, (2, 40))
    sp[1] = sp[1].clamp(max=2)                                       # the second sample has 3 superpoints
    words, wmask = torch.randn(2, 5, 384), torch.ones(2, 5, dtype=torch.bool)
    out = m(xyz, rgb, words, wmask, sp=sp)
    assert out.shape == (2, 40) and torch.isfinite(out).all()
    for b in range(2):
        for s in sp[b].unique():
            vals = out[b, sp[b] == s]
            assert torch.allclose(vals, vals[0].expand_as(vals))
    # query points: a known superpoint gets its logit, one without backbone points gets −10
    qsp = torch.tensor([[0, 4, 9], [1, 3, 4]])
    q = m(xyz, rgb, words, wmask, torch.rand(2, 3, 3), torch.rand(2, 3, 3), sp=sp, query_sp=qsp)
    assert q[0, 0] == out[0, sp[0] == 0][0] and q[0, 2] == -10.0
    assert q[1, 1] == -10.0 and q[1, 2] == -10.0                     # sample 1 has no superpoint 3 or 4
    out.sum().backward()
    assert all(p.grad is not None for p in m.parameters())           # DDP needs every parameter used
    with pytest.raises(ValueError, match="superpoint ids"):
        m(xyz, rgb, words, wmask)


def test_the_superpoint_backbone_learns_the_red_object():
    # "the red object" among coloured superpoints: the logit must follow the words and the colour
    from resem3d.trainer.losses import seg_loss

    m = _sp_model()
    opt = torch.optim.Adam(m.parameters(), lr=5e-3)
    g = torch.Generator().manual_seed(0)
    red_words = torch.randn(1, 4, 384, generator=g)
    for _ in range(60):
        xyz = torch.rand(8, 60, 3, generator=g) * 3
        sp = torch.arange(6).repeat_interleave(10).expand(8, -1)
        rgb = torch.rand(8, 6, 3, generator=g).repeat_interleave(10, 1) * 0.5
        red = torch.randint(0, 6, (8,), generator=g)
        for b in range(8):
            rgb[b, sp[b] == red[b]] = torch.tensor([0.95, 0.05, 0.05])
        target = sp == red[:, None]
        words = red_words.expand(8, -1, -1)
        loss = seg_loss(m(xyz, rgb, words, torch.ones(8, 4, dtype=torch.bool), sp=sp), target).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        pred = m(xyz, rgb, words, torch.ones(8, 4, dtype=torch.bool), sp=sp) >= 0
    assert (pred == target).float().mean() > 0.95
