"""Physics-constrained CEM over object placements (reference §2.2, §2.5).

Sampling: per optimised object a 6-D perturbation a = (Δt, ω) (translation in metres in
the world frame, axis-angle in radians); all objects' blocks are concatenated and drawn
from N(μ, diag σ²). Initial μ = 0 and σ per block, mapped from the official Y-up config
to our z-up frame: official std trans (x, y, z) = (0.05, 0.005, 0.05) and rot
(rx, ry, rz) = (0.005, 0.05, 0.005) with y up become, with z up,
trans (x, y, z) = (0.05, 0.05, 0.005) and rot (rx, ry, rz) = (0.005, 0.005, 0.05): large
on horizontal translation and yaw (about the vertical), 0.005 on vertical translation
and on tilts.

Update (official "cem" with "topk_std"): elites = the best `elite_frac` (2.5 %) of the
population; with keep_best the worst elite is replaced by the best-ever sample; μ, σ =
mean and std of the elites, σ + 1e-5. 15 iterations per episode, 2 episodes warm-started
with "prev_mean_std" (μ and σ carried over); a stage stops early once the best energy is
below 0.01; the result is the best-ever sample. Choices of ours for a CPU population
(default `population` = 64 instead of the GPU's 2048, so a 10-object scene finishes in
about a minute on 2 cores): at least `min_elites` = 4 elites (int(64·0.025) = 1 would
collapse σ to 1e-5 at once), and the current mean is always one of the samples
(`include_mean`), so the best-ever is never worse than the unperturbed placement; and,
optionally (`patience` > 0; the pipeline's CPU default is 5), a stage also stops once the
best energy has gained less than `min_gain` (0.002) over the last `patience` iterations
(on the synthetic scenes the local stages plateau after ~8 of their 30 iterations).

Stages (`optimise_scene`):
1. Local groups: by a post-order DFS of the tree, every non-root node with movable
   children makes a group [node] + its movable children, deepest first; the groups are
   run in reverse (top-down). The group root is pinned (a static body) at its settled
   pose if an earlier group settled it, else at its reference; its static ancestors on
   the support chain are loaded too. Children's reference poses are carried rigidly with
   the root's settled pose; placed orientation = R_ref · R(ω) (the official q_ref ⊗ q(ω)).
   Collisions count among root + children. The children's settled poses of the best
   sample are recorded.
2. Joint: the entities are the movable objects whose parent is a root or a fixed object
   (the top of every movable chain; with two-level trees these are the official "group
   roots + movable objects not in any group"). Each entity carries its movable
   descendants rigidly (their poses relative to it from stage 1). All movable objects
   are dynamic, fixed objects static; collisions count among all objects.
The final poses are the settled poses (60 steps) of the chosen sample of the last stage
(the best-ever one, or with verification the one it picks).

Joint settle (a deviation of ours, `joint_steps`; the pipeline's default is 120): the
joint stage's energy settles each candidate for 120 steps (2 s, the stability metric's
and REST3D replay's settle) instead of the official 60; the velocity is still read at
step 15 and the terms and weights are the official ones. Why: the tops of 3-high stacks
tip over slowly, inside 2 s but not inside 1 s, so the 60-step energy could not tell them
from settled ones. Measured on the tuning seeds 100 / 101 with 20 objects (noise on,
population 64): stability 0.90 / 0.90 -> 1.00 / 0.95, collision 0, similar seconds on the
loaded machine (234 s vs 220 s for seed 100, both at load 11-14). The local stages keep
60 steps (their group root is pinned, so their children's tips show up sooner).

Verification (a choice of ours, `verify_pool` > 0; the pipeline's default is 0 = off): the
energy sees only a 60-step (1 s) settle, so a slow tip (the top of a 3-high stack turning
over in the 2 s stability settle) scores as settled. Each stage therefore keeps its
`verify_pool` lowest-energy samples over all iterations, settles each one's 60-step poses
again from rest for `verify_steps` = 120 steps (2 s: REST3D's replay settle and our
stability metric's) in the same scene, and returns the pooled sample with the fewest
pairs colliding when settled, then the fewest objects that moved >= 1 cm or turned >= 5°
in that re-settle, then the lowest energy (`verify`). The energy terms and weights of the
iterations are the official ones; verification only chooses among their best samples.
Measured alone (without the joint settle) on seeds 100 / 101 with 20 objects: stability
0.90 / 0.95 against 0.90 / 0.90, so it is kept as an option, off by default (the joint
settle gained more, and the two together were not measured).
With `final_settle` the joint stage returns the chosen sample's re-settled poses (the
replay's 120 steps applied before export) instead of its 60-step ones.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from resem3d import config as cfg
from resem3d.reconstruction.executors import Evaluation, SettleProblem
from resem3d.reconstruction.physics import BodySpec, PhysicsParams
from resem3d.reconstruction.energy import EnergyWeights
from resem3d.reconstruction.scene_tree import SceneTree

INIT_STD = np.array([0.05, 0.05, 0.005, 0.005, 0.005, 0.05])


@dataclass(kw_only=True)
class CEMConfig:
    population: int = 64
    iterations: int = 15
    episodes: int = 2
    elite_frac: float = 0.025
    min_elites: int = 4
    keep_best: bool = True
    threshold: float = 0.01
    include_mean: bool = True
    init_std: tuple[float, ...] = tuple(INIT_STD)
    seed: int = 0
    patience: int = 0               # > 0: also stop once the best energy gained < min_gain over this many iterations
    min_gain: float = 0.002
    verify_pool: int = 0            # > 0: re-settle this many best candidates of a stage from rest (module docstring)
    verify_steps: int = 120         # ... for this many steps (2 s, the stability metric's and REST3D replay's settle)
    verify_disp: float = 0.01       # an object that moves >= verify_disp m or turns >= verify_rot_deg in it is unsettled
    verify_rot_deg: float = 5.0
    joint_steps: int = 0            # > 0 (pipeline default 120): the joint stage's energy settles this many steps instead of params.total_steps
    final_settle: bool = False      # with verify_pool: the joint stage returns the chosen candidate's re-settled poses

    def __post_init__(self) -> None:
        s = "reconstruction.cem"
        cfg.check(self.population >= 2, s, "population", self.population, "an integer >= 2")
        cfg.check(self.iterations >= 1, s, "iterations", self.iterations, "an integer >= 1")
        cfg.check(self.episodes >= 1, s, "episodes", self.episodes, "an integer >= 1")
        cfg.check(0 < self.elite_frac <= 1, s, "elite_frac", self.elite_frac, "a fraction in (0, 1]")
        cfg.check(1 <= self.min_elites <= self.population, s, "min_elites", self.min_elites, "1 .. population")
        cfg.check(len(self.init_std) == 6 and all(v > 0 for v in self.init_std), s, "init_std", self.init_std,
                  "six positive numbers (tx, ty, tz, rx, ry, rz)")
        cfg.check(self.patience >= 0, s, "patience", self.patience, "an integer >= 0 (0 = off)")
        cfg.check(self.min_gain >= 0, s, "min_gain", self.min_gain, "a number >= 0")
        cfg.check(self.verify_pool >= 0, s, "verify_pool", self.verify_pool, "an integer >= 0 (0 = off)")
        cfg.check(self.joint_steps >= 0, s, "joint_steps", self.joint_steps, "an integer >= 0 (0 = params.total_steps)")
        cfg.check(self.verify_steps >= 1, s, "verify_steps", self.verify_steps, "an integer >= 1")

    @property
    def n_elite(self) -> int:
        return min(self.population, max(self.min_elites, int(self.population * self.elite_frac)))


@dataclass
class CEMResult:
    best_x: np.ndarray
    best_energy: float
    best_terms: np.ndarray | None
    best_settled: np.ndarray | None
    history: list[float] = field(default_factory=list)      # best-ever energy after each iteration
    iterations: int = 0
    pool_x: np.ndarray | None = None          # the `verify_pool` lowest-energy samples seen, best first
    pool_energy: np.ndarray | None = None
    pool_terms: np.ndarray | None = None
    pool_settled: np.ndarray | None = None


def _merge_pool(res: CEMResult, X: np.ndarray, ev: Evaluation, k: int) -> None:
    """Keep the k lowest-energy samples over all iterations in `res.pool_*`."""
    E = np.asarray(ev.energy, float)
    if res.pool_x is None:
        px, pe, pt, ps = X, E, ev.terms, ev.settled
    else:
        px, pe = np.concatenate([res.pool_x, X]), np.concatenate([res.pool_energy, E])
        pt, ps = np.concatenate([res.pool_terms, ev.terms]), np.concatenate([res.pool_settled, ev.settled])
    order = np.argsort(pe, kind="stable")[:k]
    res.pool_x, res.pool_energy = px[order].copy(), pe[order].copy()
    res.pool_terms, res.pool_settled = pt[order].copy(), ps[order].copy()


def cem(evaluate: Callable[[np.ndarray], Evaluation], n_blocks: int, config: CEMConfig,
        progress: Callable[[int, float], None] | None = None) -> CEMResult:
    """Minimise the energy over (P, 6·n_blocks) samples; see the module docstring."""
    rng = np.random.default_rng(config.seed)
    D = 6 * n_blocks
    mu = np.zeros(D)
    sigma = np.tile(np.asarray(config.init_std, float), n_blocks)
    best = CEMResult(np.zeros(D), np.inf, None, None)
    it = 0
    for _ep in range(config.episodes):
        for _ in range(config.iterations):
            X = mu + sigma * rng.standard_normal((config.population, D))
            if config.include_mean:
                X[0] = mu
            ev = evaluate(X)
            E = np.asarray(ev.energy, float)
            i = int(np.argmin(E))
            if E[i] < best.best_energy:
                best.best_x, best.best_energy = X[i].copy(), float(E[i])
                best.best_terms, best.best_settled = ev.terms[i].copy(), ev.settled[i].copy()
            if config.verify_pool:
                _merge_pool(best, X, ev, config.verify_pool)
            k = config.n_elite
            idx = np.argpartition(E, k - 1)[:k] if k < len(E) else np.arange(len(E))
            elites = X[idx].copy()
            if config.keep_best:
                elites[int(np.argmax(E[idx]))] = best.best_x
            mu = elites.mean(0)
            sigma = elites.std(0) + 1e-5
            it += 1
            best.history.append(best.best_energy)
            if progress is not None:
                progress(it, best.best_energy)
            if best.best_energy < config.threshold:
                best.iterations = it
                return best
            if (config.patience and len(best.history) > config.patience
                    and best.history[-1 - config.patience] - best.history[-1] < config.min_gain):
                best.iterations = it
                return best
        # warm start "prev_mean_std": μ and σ carry over to the next episode
    best.iterations = it
    return best


def verify(executor, problem: SettleProblem, res: CEMResult, config: CEMConfig) -> dict:
    """Choose a stage's result among its pool by a longer settle (module docstring, "Verification").

    Each pooled candidate's settled poses (the 60-step ones the energy scored) are settled
    again from rest for `verify_steps` steps in the stage's own scene (same bodies, statics
    and supports); an object that moves >= `verify_disp` or turns >= `verify_rot_deg` is
    unsettled. The choice is the candidate with, in order: the fewest pairs colliding when
    settled (the energy's settled_pen term; never trade a collision for stability), the
    fewest unsettled objects, the lowest energy. `res.best_*` is replaced by it; returns
    {"index", "unsettled" (per pooled candidate), "best_unsettled_before", "resettled" (the
    chosen candidate's poses after the re-settle)}."""
    from dataclasses import replace

    from resem3d.reconstruction.energy import rotation_angle

    start = res.pool_settled
    vp = replace(problem, params=replace(problem.params, total_steps=config.verify_steps,
                                         vel_steps=min(problem.params.vel_steps, config.verify_steps)),
                 key=problem.key + "/verify", place_pen=False)
    ev = executor.evaluate(vp, start)
    end = ev.settled
    disp = np.linalg.norm(end[..., :3, 3] - start[..., :3, 3], axis=-1)
    rot = np.degrees(rotation_angle(end[..., :3, :3], start[..., :3, :3]))
    unsettled = ((disp >= config.verify_disp) | (rot >= config.verify_rot_deg)).sum(1)
    pen = np.asarray(res.pool_terms)[:, 5]
    i = int(np.lexsort((res.pool_energy, unsettled, pen))[0])
    out = {"index": i, "unsettled": unsettled.tolist(), "best_unsettled_before": int(unsettled[0]),
           "resettled": end[i].copy()}
    res.best_x, res.best_energy = res.pool_x[i].copy(), float(res.pool_energy[i])
    res.best_terms, res.best_settled = res.pool_terms[i].copy(), res.pool_settled[i].copy()
    return out


# -- poses from samples -----------------------------------------------------------------------
def axis_angle_matrix(w: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of axis-angle vectors (..., 3); identity for |ω| < 1e-8."""
    w = np.asarray(w, float)
    th = np.linalg.norm(w, axis=-1, keepdims=True)
    k = np.where(th > 1e-8, w / np.maximum(th, 1e-12), 0.0)
    K = np.zeros(w.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -k[..., 2], k[..., 1]
    K[..., 1, 0], K[..., 1, 2] = k[..., 2], -k[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -k[..., 1], k[..., 0]
    s, c = np.sin(th)[..., None], np.cos(th)[..., None]
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def perturb(reference: np.ndarray, X: np.ndarray, *, body_frame: bool) -> np.ndarray:
    """(P, n, 4, 4) poses: reference (n, 4, 4) moved by samples X (P, 6n).

    Position = reference position + Δt; orientation = R_ref·R(ω) (body frame, the local
    stage's q_ref ⊗ q(ω)) or R(ω)·R_ref (world frame, the joint stage's, about the centre).
    """
    P = len(X)
    n = len(reference)
    A = X.reshape(P, n, 6)
    R = axis_angle_matrix(A[..., 3:])
    out = np.tile(np.eye(4), (P, n, 1, 1))
    Rr = reference[None, :, :3, :3]
    out[..., :3, :3] = Rr @ R if body_frame else R @ Rr
    out[..., :3, 3] = reference[None, :, :3, 3] + A[..., :3]
    return out


# -- the two stages ------------------------------------------------------------------------------
@dataclass
class SceneState:
    """What the optimiser needs: local hulls, reference poses, the tree and the fixed set."""

    hulls: dict[str, np.ndarray]
    reference: dict[str, np.ndarray]          # canonicalised 4x4 poses
    tree: SceneTree
    fixed: set[str]
    parts: dict[str, list[np.ndarray]] = field(default_factory=dict)

    def movable(self, name: str) -> bool:
        return name not in self.fixed and name not in self.tree.roots

    def body(self, name: str, dynamic: bool) -> BodySpec:
        return BodySpec(name, self.hulls[name], dynamic, self.parts.get(name))


def local_groups(tree: SceneTree, movable: Callable[[str], bool]) -> list[list[str]]:
    """[node, movable children...] for every non-root node with movable children, deepest first."""
    out: list[list[str]] = []

    def visit(n: str) -> None:
        for c in tree.children_of(n):
            visit(c)
        if n not in tree.roots:
            kids = [c for c in tree.children_of(n) if movable(c)]
            if kids:
                out.append([n, *kids])

    for r in tree.roots:
        visit(r)
    for n in tree.nodes:          # nodes without an edge act as floor children
        if tree.edge_of(n) is None:
            visit(n)
    return out


def ancestors(tree: SceneTree, name: str) -> list[str]:
    out, cur = [], tree.parent_of(name)
    while cur is not None and cur not in tree.roots:
        out.append(cur)
        cur = tree.parent_of(cur)
    return out


def descendants(tree: SceneTree, name: str) -> list[str]:
    out = []
    for c in tree.children_of(name):
        out.append(c)
        out.extend(descendants(tree, c))
    return out


def optimise_scene(state: SceneState, executor, config: CEMConfig, *, params: PhysicsParams | None = None,
                   weights: EnergyWeights | None = None, ground_z: float = 0.0,
                   progress: Callable[..., None] | None = None) -> tuple[dict[str, np.ndarray], dict]:
    """Both CEM stages; returns ({name: final 4x4 pose}, info with per-stage histories).

    progress(stage, fraction, iteration=..., energy=...) after every CEM iteration, stage
    "optimise_local" or "optimise_joint"; an exception raised by it propagates.
    """
    params = params or PhysicsParams()
    weights = weights or EnergyWeights()
    tree = state.tree
    poses = {n: np.array(T, float) for n, T in state.reference.items()}
    settled_reg: set[str] = set()
    info: dict = {"local": [], "joint": None}
    groups = local_groups(tree, state.movable)
    total_iters = config.iterations * config.episodes
    for gi, group in enumerate(reversed(groups)):
        root, kids = group[0], group[1:]
        root_pose = poses[root]
        carry = root_pose @ np.linalg.inv(state.reference[root]) if root in settled_reg else np.eye(4)
        ref = np.array([carry @ state.reference[k] for k in kids])
        statics = [root] + [a for a in ancestors(tree, root)]
        bodies = [state.body(s, False) for s in statics] + [state.body(k, True) for k in kids]
        names = statics + kids
        pen_idx = [names.index(root)] + list(range(len(statics), len(names)))
        pairs = [(i, j) for a, i in enumerate(pen_idx) for j in pen_idx[a + 1:]]
        problem = SettleProblem(bodies, [poses[s] for s in statics], ref, pairs, True, params, weights, ground_z)

        def ev(X, problem=problem, ref=ref):
            return executor.evaluate(problem, perturb(ref, X, body_frame=True))

        def prog(it, e, gi=gi):
            if progress is not None:
                progress("optimise_local", (gi + it / total_iters) / max(1, len(groups)), iteration=it, energy=e,
                         group=root)

        res = cem(ev, len(kids), config, prog)
        ver = verify(executor, problem, res, config) if config.verify_pool else None
        for k, kid in enumerate(kids):
            poses[kid] = res.best_settled[k]
            settled_reg.add(kid)
        info["local"].append({"root": root, "children": kids, "energy": res.best_energy, "history": res.history,
                              "iterations": res.iterations,
                              "verify": None if ver is None else {k: v for k, v in ver.items() if k != "resettled"}})
    # joint stage
    entities = [n for n in tree.bfs() if state.movable(n)
                and (tree.parent_of(n) in (None, *tree.roots) or not state.movable(tree.parent_of(n)))]
    if entities:
        members = {e: [d for d in descendants(tree, e) if state.movable(d)] for e in entities}
        dyn = [n for e in entities for n in [e, *members[e]]]
        fixed_objs = [n for n in tree.nodes if not state.movable(n)]
        bodies = [state.body(f, False) for f in fixed_objs] + [state.body(n, True) for n in dyn]
        nb = len(bodies)
        pairs = [(i, j) for i in range(nb) for j in range(i + 1, nb)]
        ref = np.array([poses[n] for n in dyn])
        ent_ref = np.array([poses[e] for e in entities])
        rel = {n: np.linalg.inv(poses[e]) @ poses[n] for e in entities for n in members[e]}
        jparams = replace(params, total_steps=config.joint_steps) if config.joint_steps else params
        problem = SettleProblem(bodies, [poses[f] for f in fixed_objs], ref, pairs, True, jparams, weights, ground_z)

        def place(X):
            E = perturb(ent_ref, X, body_frame=False)              # (P, n_ent, 4, 4)
            out = np.empty((len(X), len(dyn), 4, 4))
            k = 0
            for ei, e in enumerate(entities):
                out[:, k] = E[:, ei]
                k += 1
                for m in members[e]:
                    out[:, k] = E[:, ei] @ rel[m]
                    k += 1
            return out

        def evj(X):
            return executor.evaluate(problem, place(X))

        def progj(it, e):
            if progress is not None:
                progress("optimise_joint", it / total_iters, iteration=it, energy=e)

        res = cem(evj, len(entities), config, progj)
        ver = verify(executor, problem, res, config) if config.verify_pool else None
        final = ver["resettled"] if (ver is not None and config.final_settle) else res.best_settled
        for k, n in enumerate(dyn):
            poses[n] = final[k]
        info["joint"] = {"entities": entities, "energy": res.best_energy, "history": res.history,
                         "iterations": res.iterations, "terms": None if res.best_terms is None else res.best_terms.tolist(),
                         "verify": None if ver is None else {k: v for k, v in ver.items() if k != "resettled"}}
    return poses, info
