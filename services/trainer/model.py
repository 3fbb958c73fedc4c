"""The 3D-RES network: point encoder, language head, cross-attention fusion, upsampling mask decoder.

- Point encoder (PointNet++-style): a per-point MLP on (centred xyz, rgb − 0.5) of the backbone
  points, then two set-abstraction levels (`centers1` and `centers2` centres: by default the first
  points of the randomly ordered input, i.e. random sampling, which costs nothing on 2 CPU cores;
  `sampling="fps"` uses farthest point sampling instead; k-nearest-neighbour grouping with relative positions, shared MLP, max pooling).
  The second level is propagated back to the first by 3-NN inverse-distance interpolation.
- Language: frozen MiniLM token features (see text.py) through a small trainable MLP head.
- Fusion: `fusion_layers` pre-norm blocks on the level-1 tokens (+ a learned positional encoding of
  their coordinates): self-attention among points (relations between objects), cross-attention from
  points to words, feed-forward.
- Decoder: the fused level-1 features are interpolated (3-NN, inverse distance) to every query point
  and joined with that point's own per-point features; an MLP gives per-point mask features m_p, and
  the logit is ⟨q, m_p⟩/8 + b with q the expression's query vector (its mean word feature, which
  attends once to the fused point tokens), a MaskFormer/3D-STMN-style dynamic mask head: language and
  geometry meet multiplicatively, which learns much faster than an MLP on concatenated features.
  A direct path is added to that logit: ⟨q_d, f_d(p)⟩/8 with q_d an MLP of the mean word feature
  (no attention) and f_d an MLP of the point's own (centred xyz, rgb − 0.5). Without it the
  contextual bilinear product collapsed to a constant in the first ~20 steps (logit std 0.14 →
  0.008: the random variation costs BCE, and shrinking it is the fastest descent) and stayed on that
  plateau for hundreds of steps: a run on 1340 labelled expressions and 240 steps never predicted a
  positive point (the benchmark's 0.0 mIoU at 10 %), and even "the red object" → its red points took
  ~160 steps; with the direct path it is learnt in ~60 (tests/trainer/test_train.py).
- `mask_head="cosine"` (a choice of ours; "dot" is the product above and the default of old
  checkpoints): the contextual term is s·cos(q, m_p) with a learnt scale s (starting at 5) instead
  of ⟨q, m_p⟩/8. A product of two small vectors has small gradients in both (the collapse above is
  that saddle); normalised, the term cannot shrink to 0 and only the directions are learnt. On the
  held-out synthetic set (seed 100, 10 % labels, 600 steps, lr 5e-3) it reached a training loss of
  0.97 vs 1.03 and a test mIoU of 13.7 vs 12.1 (200 expressions, load ~12).

`backbone="superpoints"` (3D-STMN's design, reference-facts §3.2: its masks are superpoint masks)
replaces the set abstraction by superpoint tokens (superpoints.py gives the point → superpoint map,
an input of the model): a per-point MLP of ((xyz − the superpoint's centre)/0.3, rgb − 0.5, xyz/3),
max- and mean-pooled over each superpoint's points, plus an MLP of the superpoint's centre, extent,
mean colour and log point count. The fusion blocks run on these tokens (empty ones masked), the
query attends to them, and the mask head gives one logit per superpoint (the direct path reads the
superpoint's centre and mean colour); a point's logit is its superpoint's, so a predicted mask is a
union of whole superpoints. A 1 % model learns which object is meant, not where its edge is: on the
held-out synthetic set (seed 100) a 1 % point model chose the right object (the highest mean
probability) for 17 % of 300 validation expressions, and snapping its mask to whole objects moved
its mIoU only from 10.0 to 11.5; the superpoint model at the same steps chose 26 %.

The query points may be more than the backbone points (all points of a 50k-point cloud while the
backbone sees `num_points` of them), which is how prediction covers every point. Coordinates are
centred inside the model (mean x, y and minimum z of the backbone points), so it sees the same frame
for the backbone and the queries. No batch norm (small batches, DDP).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from resem3d.config import check


@dataclass(kw_only=True)
class ModelConfig:
    d_model: int = 96
    point_dim: int = 64
    centers1: int = 128
    centers2: int = 32
    knn: int = 16
    fusion_layers: int = 2
    heads: int = 4
    text_dim: int = 384
    sampling: str = "random"
    mask_head: str = "dot"      # "dot": ⟨q, m_p⟩/8; "cosine": scale·cos(q, m_p) (see the module docstring)
    backbone: str = "points"    # "points": set abstraction on points; "superpoints": superpoint tokens

    def __post_init__(self) -> None:
        s = "model"
        check(self.d_model % self.heads == 0, s, "d_model", self.d_model, "a multiple of heads")
        check(self.centers1 >= self.centers2 >= 4, s, "centers1", self.centers1, ">= centers2 >= 4")
        check(self.knn >= 1, s, "knn", self.knn, ">= 1")
        check(self.fusion_layers >= 1, s, "fusion_layers", self.fusion_layers, ">= 1")
        check(self.sampling in ("random", "fps"), s, "sampling", self.sampling, "'random' or 'fps'")
        check(self.mask_head in ("dot", "cosine"), s, "mask_head", self.mask_head, "'dot' or 'cosine'")
        check(self.backbone in ("points", "superpoints"), s, "backbone", self.backbone,
              "'points' or 'superpoints'")

    def to_dict(self) -> dict:
        return asdict(self)


def mlp(*dims: int, last_act: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if i < len(dims) - 2 or last_act:
            layers += [nn.LayerNorm(dims[i + 1]), nn.GELU()]
    return nn.Sequential(*layers)


def farthest_point_sample(xyz: torch.Tensor, m: int) -> torch.Tensor:
    """(B, N, 3) -> (B, m) indices, starting at point 0 (inputs arrive in random order)."""
    B, N, _ = xyz.shape
    m = min(m, N)
    idx = torch.empty(B, m, dtype=torch.long, device=xyz.device)
    dist = torch.full((B, N), float("inf"), device=xyz.device)
    far = torch.zeros(B, dtype=torch.long, device=xyz.device)
    ar = torch.arange(B, device=xyz.device)
    for i in range(m):
        idx[:, i] = far
        c = xyz[ar, far].unsqueeze(1)
        dist = torch.minimum(dist, ((xyz - c) ** 2).sum(-1))
        far = dist.argmax(-1)
    return idx


def gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (B, N, C), idx (B, ...) -> (B, ..., C)."""
    B = x.shape[0]
    flat = idx.reshape(B, -1)
    out = torch.gather(x, 1, flat.unsqueeze(-1).expand(-1, -1, x.shape[-1]))
    return out.reshape(*idx.shape, x.shape[-1])


def knn(query: torch.Tensor, ref: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """k nearest `ref` points of each `query` point: (distances², indices), each (B, Q, k)."""
    d = torch.cdist(query, ref)
    k = min(k, ref.shape[1])
    dist, idx = d.topk(k, dim=-1, largest=False)
    return dist ** 2, idx


def interpolate(dst: torch.Tensor, src: torch.Tensor, feats: torch.Tensor, chunk: int = 16384) -> torch.Tensor:
    """3-NN inverse-squared-distance interpolation of src features (B, S, C) at dst points (B, Q, 3)."""
    outs = []
    for start in range(0, dst.shape[1], chunk):
        d2, idx = knn(dst[:, start:start + chunk], src, 3)
        w = 1.0 / (d2 + 1e-8)
        w = w / w.sum(-1, keepdim=True)
        outs.append((gather(feats, idx) * w.unsqueeze(-1)).sum(-2))
    return torch.cat(outs, 1)


class SetAbstraction(nn.Module):
    """FPS centres, kNN groups; max over the group of ReLU(W_f·f_j + W_r·(p_j − c)/0.3), then an MLP.

    The first layer is linear, so it is applied to the N points before grouping (PointNet++'s
    shared MLP with one grouped layer), which keeps the grouped tensor to one add and one max.
    """

    def __init__(self, in_dim: int, out_dim: int, centers: int, k: int) -> None:
        super().__init__()
        self.centers, self.k = centers, k
        self.feat = nn.Linear(in_dim, out_dim)
        self.rel = nn.Linear(3, out_dim, bias=False)
        self.post = mlp(out_dim, out_dim)

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor, fps: bool) -> tuple[torch.Tensor, torch.Tensor]:
        if fps:
            cxyz = gather(xyz, farthest_point_sample(xyz, self.centers))
        else:  # the first points: a random sample when the points come in random order
            cxyz = xyz[:, : self.centers]
        _, nidx = knn(cxyz, xyz, self.k)
        rel = (gather(xyz, nidx) - cxyz.unsqueeze(2)) / 0.3
        grouped = F.relu(gather(self.feat(feats), nidx) + self.rel(rel))
        return cxyz, self.post(grouped.max(dim=2).values)


class FusionBlock(nn.Module):
    def __init__(self, d: int, heads: int) -> None:
        super().__init__()
        self.n1, self.n2, self.n3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.self_attn = nn.MultiheadAttention(d, heads, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(d, heads, batch_first=True)
        self.ffn = nn.Sequential(nn.Linear(d, 2 * d), nn.GELU(), nn.Linear(2 * d, d))

    def forward(self, h: torch.Tensor, w: torch.Tensor, wpad: torch.Tensor, hpad: torch.Tensor | None = None
                ) -> torch.Tensor:
        x = self.n1(h)
        h = h + self.self_attn(x, x, x, key_padding_mask=hpad, need_weights=False)[0]
        h = h + self.cross_attn(self.n2(h), w, w, key_padding_mask=wpad, need_weights=False)[0]
        return h + self.ffn(self.n3(h))


class RefSegModel(nn.Module):
    def __init__(self, cfg: ModelConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or ModelConfig()
        d, p = cfg.d_model, cfg.point_dim
        if cfg.backbone == "points":
            self.point_mlp = mlp(6, 32, p)
            self.sa1 = SetAbstraction(p, d, cfg.centers1, cfg.knn)
            self.sa2 = SetAbstraction(d, d, cfg.centers2, cfg.knn)
            self.up = mlp(2 * d, d)
            self.pos = mlp(3, 64, d, last_act=False)
        else:
            self.point_mlp = mlp(9, 32, p)                 # (xyz − superpoint centre)/0.3, rgb − 0.5, xyz/3
            self.sp_mlp = mlp(2 * p, d, d)                 # [max, mean] over the superpoint's points
            self.sp_geo = mlp(10, 64, d, last_act=False)   # centre, extent, mean colour, log(points)
        self.lang = nn.Sequential(nn.Linear(cfg.text_dim, d), nn.GELU(), nn.Linear(d, d), nn.LayerNorm(d))
        self.fusion = nn.ModuleList(FusionBlock(d, cfg.heads) for _ in range(cfg.fusion_layers))
        # per-point (superpoint) mask features
        self.head = nn.Sequential(*mlp(d + p if cfg.backbone == "points" else d, 64), nn.Linear(64, 64))
        self.query_in = nn.Linear(d, d)
        self.query_attn = nn.MultiheadAttention(d, cfg.heads, batch_first=True)
        self.query_out = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, 64))
        # the direct path: the pooled expression against each point's own features (colour, height)
        self.direct_q = nn.Sequential(nn.Linear(cfg.text_dim, 64), nn.GELU(), nn.Linear(64, 64))
        self.direct_f = nn.Sequential(nn.Linear(6, 64), nn.GELU(), nn.Linear(64, 64))
        # start at the prior of a target point (~10 % of a room), not at 50 %: the all-negative
        # plateau of BCE + Dice is left sooner
        self.bias = nn.Parameter(torch.tensor(-2.0))
        if cfg.mask_head == "cosine":  # log of the cosine's scale, learnt (starts at 5)
            self.log_scale = nn.Parameter(torch.tensor(5.0).log())

    @staticmethod
    def _pool(values: torch.Tensor, flat: torch.Tensor, size: int, how: str) -> torch.Tensor:
        """Per-superpoint reduction of (B, N, C) values by flat ids (B·N,) -> (size, C)."""
        c = values.shape[-1]
        out = values.new_zeros(size, c)
        idx = flat.unsqueeze(-1).expand(-1, c)
        return out.scatter_reduce(0, idx, values.reshape(-1, c), reduce=how, include_self=False)

    def _superpoint_logits(self, xyz, rgb, sp, words, word_mask) -> torch.Tensor:
        """Superpoint tokens -> one logit per superpoint (B, S); S = max id + 1, empty ones −10."""
        B, N, _ = xyz.shape
        S = int(sp.max()) + 1
        flat = (sp + torch.arange(B, device=sp.device).unsqueeze(1) * S).reshape(-1)
        count = torch.bincount(flat, minlength=B * S).reshape(B, S)
        valid = count > 0
        centre = self._pool(xyz, flat, B * S, "mean").reshape(B, S, 3)
        lo = self._pool(xyz, flat, B * S, "amin").reshape(B, S, 3)
        hi = self._pool(xyz, flat, B * S, "amax").reshape(B, S, 3)
        colour = self._pool(rgb, flat, B * S, "mean").reshape(B, S, 3)
        rel = (xyz - centre.reshape(B * S, 3)[flat].reshape(B, N, 3)) / 0.3
        f0 = self.point_mlp(torch.cat([rel, rgb - 0.5, xyz / 3.0], -1))
        pooled = torch.cat([self._pool(f0, flat, B * S, "amax"), self._pool(f0, flat, B * S, "mean")], -1)
        geo = torch.cat([centre, hi - lo, colour - 0.5, torch.log1p(count.to(xyz.dtype)).unsqueeze(-1)], -1)
        h = self.sp_mlp(pooled.reshape(B, S, -1)) + self.sp_geo(geo)
        w = self.lang(words)
        hpad = ~valid
        for block in self.fusion:
            h = block(h, w, ~word_mask, hpad)
        logits = self._mask_logits(h, w, words, word_mask, self.head(h), torch.cat([centre, colour - 0.5], -1), hpad)
        return torch.where(valid, logits, torch.full_like(logits, -10.0))

    def _mask_logits(self, h, w, words, word_mask, feats, own, hpad=None) -> torch.Tensor:
        """The dynamic mask head and the direct path: mask features (B, Q, 64) and each query's own
        (centre or xyz, rgb − 0.5) (B, Q, 6) -> logits (B, Q). The expression's query is its mean
        word feature, attending to the fused tokens h (those in `hpad` masked)."""
        wm = word_mask.unsqueeze(-1).to(w.dtype)
        count = wm.sum(1, keepdim=True).clamp(min=1)
        q = self.query_in((w * wm).sum(1, keepdim=True) / count)
        q = self.query_out(q + self.query_attn(q, h, h, key_padding_mask=hpad, need_weights=False)[0])  # (B, 1, 64)
        if self.cfg.mask_head == "cosine":
            ctx = self.log_scale.exp() * (F.normalize(feats, dim=-1) * F.normalize(q, dim=-1)).sum(-1)
        else:
            ctx = (feats * q).sum(-1) / 8.0
        qd = self.direct_q((words * wm).sum(1, keepdim=True) / count)
        return ctx + (self.direct_f(own) * qd).sum(-1) / 8.0 + self.bias

    @staticmethod
    def _origin(xyz: torch.Tensor) -> torch.Tensor:
        o = xyz.mean(1, keepdim=True).clone()
        o[..., 2] = xyz[..., 2].min(1).values.unsqueeze(1)
        return o

    def forward(self, xyz: torch.Tensor, rgb: torch.Tensor, words: torch.Tensor, word_mask: torch.Tensor,
                query_xyz: torch.Tensor | None = None, query_rgb: torch.Tensor | None = None,
                sp: torch.Tensor | None = None, query_sp: torch.Tensor | None = None) -> torch.Tensor:
        """Backbone points (B, N, 3) + colours in [0, 1], words (B, L, 384) with mask (B, L) -> logits (B, Q).

        The superpoint backbone also takes the superpoint id of every backbone point, `sp` (B, N), and
        of every query point, `query_sp` (B, Q): a point's logit is its superpoint's.
        """
        o = self._origin(xyz)
        xyz = xyz - o
        if self.cfg.backbone == "superpoints":
            if sp is None or (query_xyz is not None and query_sp is None):
                raise ValueError("the superpoint backbone needs the superpoint ids of its points")
            logits = self._superpoint_logits(xyz, rgb, sp, words, word_mask)
            # a query point whose superpoint has no backbone point (id >= S, or an empty one) gets −10
            padded = torch.cat([logits, logits.new_full((logits.shape[0], 1), -10.0)], 1)
            ids = sp if query_xyz is None else query_sp
            return torch.gather(padded, 1, ids.clamp(max=logits.shape[1]))
        f0 = self.point_mlp(torch.cat([xyz, rgb - 0.5], -1))
        fps = self.cfg.sampling == "fps"
        c1, f1 = self.sa1(xyz, f0, fps)
        c2, f2 = self.sa2(c1, f1, fps)
        h = self.up(torch.cat([f1, interpolate(c1, c2, f2)], -1)) + self.pos(c1)
        w = self.lang(words)
        wpad = ~word_mask
        for block in self.fusion:
            h = block(h, w, wpad)
        if query_xyz is None:
            qxyz, qf = xyz, f0
        else:
            qxyz = query_xyz - o
            qf = self.point_mlp(torch.cat([qxyz, query_rgb - 0.5], -1))
        feats = self.head(torch.cat([interpolate(qxyz, c1, h), qf], -1))  # (B, Q, 64)
        qrgb = rgb if query_rgb is None else query_rgb
        return self._mask_logits(h, w, words, word_mask, feats, torch.cat([qxyz, qrgb - 0.5], -1))
