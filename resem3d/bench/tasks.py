"""The task suite: the reasoner's whole loop (offline template planner + oracle vision, perception,
the MPPI controller, the SAPIEN simulator) on the ten tasks, judged by the simulator's checks.

    resem3d bench tasks [--quick] [--variants full,no-refine,open-loop] [--settings static,disturbance]
                        [--tasks a,b] [--seeds 0-9] [--robot panda] [--limit 200] [--jobs 1]
                        [--mode realtime|lockstep] [--rev HEAD | --live] [--out PATH] [--fresh]
    resem3d bench tasks --merge A.jsonl B.jsonl [--out PATH]

The plan (benchmarks.md): the ten tasks on seeds 0-9 (the measuring seeds; tuning uses seeds 100
and above), variant `full` in both settings, `no-refine` (part-level constraints only, CoPa-like)
in the static setting and `open-loop` (constraints frozen at extraction, no tracking) in the
disturbance setting: 4 x 10 x 10 = 400 episodes. `--variants`, `--settings`, `--tasks`, `--seeds`
select a part; `--quick` is seed 0, static, full (10 episodes).

Each episode runs in its own process (`python -m resem3d.reasoner.episode`: the simulator, perception
and the reasoner as threads, the controller as a child process, on a private bus), so one episode's
failure or memory cannot touch the next. It runs the
code of one commit (`--rev`, default HEAD) from a clean export of it (`snapshot`), not the shared
working tree, which other people edit during a run; `--live` runs the working tree instead. Its record
is appended to `<out>.jsonl` (beside the JSON) as soon as it ends; the same command run again
skips what the file already holds, so an interrupted run resumes (a kill or Ctrl-C still writes
the JSON of what ran). The file belongs to one version of the loop's code (`code_fingerprint`:
the commit's loop sources plus uncommitted changes to them; a commit elsewhere, such as a results
file or another service, does not change it) and one set of resolved parameters (`fingerprint`):
a run or a merge whose records differ refuses, naming what differs (`--fresh` sets the old file
aside instead).

Clock (`--mode`): real time by default. Lockstep (the simulator waits for each command, so a
loaded machine does not change what the controller achieves) is the default only where it runs
faster than real time; on this 2-core machine it did not (mug_to_plate seed 0, load average 8:
7.4 s simulated in 12.4 s of wall time while executing, 0.6x real time), so it is a choice.

The JSON (`benchmarks/results/tasks.json`): `params` read from the resolved configuration the
episodes report (robot, arm visibility, depth noise, distractors, grasp, planner, vision,
segmenter, clock, seeds, limit, machine load); `results[variant][setting][category]` success rates
(household, chemical, overall); `per_task[variant][setting][task]`; `failure_causes[variant][setting]`
in the paper's classes (see `classify`); `verdict_agreement`; `episode_wall_s_p50` (one episode's
process, start-up included: what an episode costs); `contact_free_rate`; `controller_step_ms_p50`,
`controller_step_ms_p90` and `controller_rate_hz_p50` (while it ran a goal, from its status messages:
the median of the episodes' medians); `episodes_with_lease_lapses`, `lease_lapses_total` and
`deadline_expiries_total` (brakes the controller did not ask for: the simulator's counters);
`runs` (every episode with its cause). A PNG
plot (`plot`) is written beside it.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from resem3d.bench import common

TASKS = ("mug_to_plate", "open_drawer", "pen_into_holder", "press_toaster_lever", "pour_beaker_into_flask",
         "tube_into_rack", "stir_beaker", "grind_in_mortar", "flask_onto_stirrer", "dropper_over_tube")
# benchmarks.md: 4 household, 6 chemistry lab (the simulator's Task.scene says the same)
CATEGORY = {t: ("household" if i < 4 else "chemical") for i, t in enumerate(TASKS)}
CATEGORIES = ("household", "chemical", "overall")
SETTINGS = ("static", "disturbance")
CAUSES = ("segmentation", "extraction", "refinement", "controller", "tracking", "other")
DEFAULT_SEEDS = tuple(range(10))
QUICK = {"variants": ("full",), "settings": ("static",), "seeds": (0,)}


@dataclass(frozen=True)
class Variant:
    settings: tuple[str, ...]
    options: tuple[tuple[str, str], ...]   # TaskRequest options (the ablations' switches)


VARIANTS = {
    "full": Variant(SETTINGS, ()),
    "no-refine": Variant(("static",), (("refine", "false"),)),
    "open-loop": Variant(("disturbance",), (("closed_loop", "false"),)),
}

# The paper's figures (simulation, static), for the plot: (household, chemical) success rates.
PAPER_STATIC = {"ReSem3D (paper)": (0.70, 0.65), "ReKep (paper)": (0.425, 0.10), "VoxPoser (paper)": (0.20, 0.366)}

REGION_MARGIN_M = 0.01   # a grounded point this far outside its target region misses it (the scale study's +1 cm)
DRIFT_M = 0.02           # a believed point this far outside its object's region at the end has drifted from it


# ---------------------------------------------------------------------------
# The plan
# ---------------------------------------------------------------------------
def parse_seeds(text: str) -> list[int]:
    """'0-9' -> 0..9; '0,2,5-7' -> [0, 2, 5, 6, 7]."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        try:
            a = int(lo)
            b = int(hi) if sep else a
        except ValueError:
            raise ValueError(f"seeds {text!r}: expected numbers and ranges such as 0-9 or 0,2,5-7") from None
        if a < 0 or b < a:
            raise ValueError(f"seeds {text!r}: {part!r} is not a range of non-negative seeds")
        seeds.extend(s for s in range(a, b + 1) if s not in seeds)
    if not seeds:
        raise ValueError(f"seeds {text!r}: no seed")
    return seeds


def _names(text: str, known, what: str) -> list[str]:
    names = [t.strip() for t in text.split(",") if t.strip()]
    unknown = [t for t in names if t not in known]
    if unknown:
        raise ValueError(f"unknown {what}(s) {unknown}; the {what}s are {', '.join(known)}")
    return names


def plan(variants, settings, tasks, seeds) -> list[tuple[str, str, str, int]]:
    """(variant, setting, task, seed) of every episode, seed by seed (an interrupted run has all the
    tasks of its first seeds); a variant runs only in the settings benchmarks.md gives it."""
    return [(v, s, t, seed) for v in variants for s in settings if s in VARIANTS[v].settings
            for seed in seeds for t in tasks]


def key_of(record: dict) -> tuple[str, str, str, int]:
    return (record["variant"], record["setting"], record["task"], int(record["seed"]))


# ---------------------------------------------------------------------------
# Parameters and the fingerprint
# ---------------------------------------------------------------------------
def run_params(record: dict) -> dict:
    """The parameters an episode ran with, read from the resolved configuration it reports
    (`config`, one table per service) and the harness's own settings; what differs between
    episodes of one run (task, seed, setting, variant, machine load) is not here."""
    cfg = record.get("config") or {}
    sim, rsn, per, ctl = (cfg.get(k, {}) for k in ("simulator", "reasoner", "perception", "controller"))
    visuals = sim.get("robot_visuals")
    return {
        "robot": sim.get("robot", record.get("robot")),
        "arm_visible": None if visuals is None else visuals != "none",
        "robot_visuals": visuals,
        "depth_noise": sim.get("depth_noise"),
        "glass_holes": sim.get("glass_holes"),
        # [min, max] per scene (seeded); None: a record from before the simulator had the setting
        "distractors": sim.get("distractors"),
        "grasp": sim.get("grasp"),
        "planner": rsn.get("planner"),
        "vision": rsn.get("vision"),
        "positional_method": rsn.get("positional_method"),
        "segmenter": per.get("segmenter"),
        "tracker": per.get("tracker"),
        "lockstep": None if "mode" not in sim else sim["mode"] == "lockstep",
        "physics_hz": sim.get("physics_hz"), "control_hz": sim.get("control_hz"), "camera_hz": sim.get("camera_hz"),
        "camera": [sim.get("cameras"), sim.get("width"), sim.get("height")],
        "mppi": [ctl.get("samples"), ctl.get("horizon"), ctl.get("trigger")],
        # the collision term against the cameras' scene field (0 = off; None: a record from before it was on)
        "scene_weight": ctl.get("scene_weight"),
        "limit_s": record.get("limit_s"),
        "templates": cfg.get("templates"),
    }


PER_EPISODE = {"simulator.task", "simulator.seed", "simulator.setting"}   # differ within one run by design


# The code an episode runs: the loop's services, the core and the messages (not the benchmarks).
LOOP_PATHS = ("services/simulator", "services/perception", "services/controller", "services/reasoner", "resem3d",
              "proto")
EXCLUDED = ("resem3d/bench/",)


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], capture_output=True, text=True, timeout=30, check=True).stdout


def code_fingerprint(rev: str = "HEAD", *, with_changes: bool = True) -> str:
    """A digest of the loop's source at `rev` (the blobs of LOOP_PATHS but resem3d/bench), plus
    the uncommitted changes to them when `with_changes`: episodes of two commits that differ only
    elsewhere (another person's reconstruction, a results file) ran the same code."""
    import hashlib

    try:
        listing = [line for line in _git("ls-tree", "-r", rev, "--", *LOOP_PATHS).splitlines()
                   if not line.split("\t", 1)[-1].startswith(EXCLUDED)]
        diff = _git("diff", rev, "--", *LOOP_PATHS, *(f":!{e}" for e in EXCLUDED)) if with_changes else ""
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    h = hashlib.sha1("\n".join(listing).encode())
    h.update(diff.encode())
    return h.hexdigest()[:12] + ("+changes" if diff else "")


def fingerprint(record: dict) -> dict:
    """What every record of one results file shares: the loop's code (`code_fingerprint`; the
    commit when a record has none), the limit and every resolved setting of the four services and
    the templates (`<table>.<field>`), but the task, seed and setting. An episode that crashed
    before it reported its configuration has the harness's part only (code, limit, robot, clock).
    A record without a code digest is known by its commit only, and matches no digest."""
    out = {"code": record.get("code") or f"commit {record.get('commit')}", "limit_s": record.get("limit_s")}
    if not record.get("config"):
        return {**out, "simulator.robot": record.get("robot"), "simulator.mode": record.get("mode")}
    for table, values in sorted(record["config"].items()):
        for k, v in sorted((values or {}).items()):
            if f"{table}.{k}" not in PER_EPISODE:
                out[f"{table}.{k}"] = v
    return out


def differences(a: dict, b: dict) -> list[str]:
    """The fields two fingerprints disagree on (over the fields both have)."""
    return [f"{k}: {a[k]!r} vs {b[k]!r}" for k in sorted(set(a) & set(b)) if a[k] != b[k]]


class MergeRefused(ValueError):
    """Records of different commits or parameters, or the same episode twice."""


def check_compatible(records: list[dict], sources: list[str] | None = None) -> None:
    """Raise MergeRefused unless every record has the first one's fingerprint and no episode
    appears twice; the message names the differing fields and where they came from."""
    if not records:
        return
    j = next((i for i, r in enumerate(records) if r.get("config")), 0)   # a full fingerprint, if any
    ref = fingerprint(records[j])
    seen: dict[tuple, int] = {}
    for i, r in enumerate(records):
        where = sources[i] if sources else f"record {i}"
        diff = differences(ref, fingerprint(r))
        if diff:
            first = sources[j] if sources else f"record {j}"
            raise MergeRefused(f"{where} ({'/'.join(map(str, key_of(r)))}) does not match {first}: "
                               + "; ".join(diff))
        k = key_of(r)
        if k in seen:
            raise MergeRefused(f"episode {'/'.join(map(str, k))} appears twice ({where} and "
                               f"{sources[seen[k]] if sources else f'record {seen[k]}'})")
        seen[k] = i


# ---------------------------------------------------------------------------
# The records file
# ---------------------------------------------------------------------------
def records_path(out: Path) -> Path:
    return out.with_suffix(".jsonl")


def load_records(path: Path) -> list[dict]:
    """The records of a JSONL file. A line cut off by an interruption (its episode is not counted,
    and runs again on resume) is skipped with a warning."""
    if not path.exists():
        return []
    out = []
    for n, line in enumerate(path.read_text().splitlines()):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            record = None
        if not isinstance(record, dict) or "task" not in record:
            print(f"warning: {path}:{n + 1} is not a whole record (an interrupted write?): skipped", file=sys.stderr)
            continue
        out.append(record)
    return out


class RecordWriter:
    """Appends one record per line and flushes it to disk at once (thread-safe)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.lock = threading.Lock()
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.exists() and path.stat().st_size and not path.read_bytes().endswith(b"\n"):
            with path.open("ab") as f:      # a line cut off by an interruption: end it
                f.write(b"\n")

    def append(self, record: dict) -> None:
        line = json.dumps(record, separators=(",", ":")) + "\n"
        with self.lock, self.path.open("a") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())


# ---------------------------------------------------------------------------
# Failure causes
# ---------------------------------------------------------------------------
def box_distance(point, center, rotation, half) -> float:
    """Distance (m) from `point` to an oriented box (0 inside); `rotation` maps box axes to the world."""
    local = np.asarray(rotation, float).T @ (np.asarray(point, float) - np.asarray(center, float))
    return float(np.linalg.norm(np.maximum(np.abs(local) - np.asarray(half, float), 0.0)))


def target_regions(names, part: str, region: str) -> list[str]:
    """The simulator regions a constraint is meant to lie in: its region (or `<part>_<region>`,
    the toaster's `lever_top`), else its part (or `<part>_<n>`, a rack's holes), else the object's
    `body`. Empty when the object has no such region (nothing to check)."""
    names = list(names)
    if region:
        return [n for n in names if n in (region, f"{part}_{region}")]
    if part:
        return [n for n in names if n == part or re.fullmatch(rf"{re.escape(part)}_\d+", n)]
    return [n for n in names if n == "body"]


def _distance(entry: dict, names: list[str]) -> float | None:
    regions = {r["name"]: r for r in entry.get("regions") or []}
    if entry.get("position") is None or not names:
        return None
    return min(box_distance(entry["position"], regions[n]["center"], regions[n]["rotation"], regions[n]["half"])
               for n in names)


def grounding_fault(record: dict) -> tuple[str, str] | None:
    """The first grounded point (in time) that missed its target, as (cause, reason):

    - a point that asks for a refined location (a region, or kind 'region') lying more than
      REGION_MARGIN_M outside its target region: 'refinement'; 'extraction' instead when its object
      has a `body` region (one that covers it) and the point lies that far outside every region of
      the object too (it is not on the object: the wrong part or object was chosen). Without a
      body region (a pen has only its end and cap) a point off the target stays 'refinement';
    - a part-level point (no region asked) more than REGION_MARGIN_M outside its part's region:
      'extraction' (wrong part chosen).
    Points whose object has no matching region are not judged."""
    for g in sorted(record.get("groundings") or [], key=lambda e: e.get("sim_time", 0.0)):
        names = [r["name"] for r in g.get("regions") or []]
        targets = target_regions(names, g.get("part", ""), g.get("region", ""))
        d = _distance(g, targets)
        if d is None or d <= REGION_MARGIN_M:
            continue
        refined = bool(g.get("region")) or g.get("kind") == "region"
        where = f"{g['id']} grounded {100 * d:.1f} cm outside {'/'.join(targets)} at sim {g.get('sim_time', 0):.1f} s"
        if refined:
            d_obj = _distance(g, names) if "body" in names else None
            if d_obj is not None and d_obj > REGION_MARGIN_M:
                return "extraction", f"{where}, off every region of {g['object']} ({100 * d_obj:.1f} cm)"
            return "refinement", where
        return "extraction", where
    return None


def final_drift(record: dict) -> tuple[str, float] | None:
    """The object the program lost sight of by the end, as (its constraint ids, metres): every one
    of its judged constraints is believed more than DRIFT_M outside its target region as the
    simulator has it then (the nearest of them gives the distance). One stale point of an object
    whose other point is right (a released mug's body point left on the gripper, its handle point
    on the handle: measured, mug_to_plate seed 0) is not a lost object."""
    by_object: dict[str, list[tuple[str, float]]] = {}
    for c in (record.get("final") or {}).get("constraints") or []:
        names = [r["name"] for r in c.get("regions") or []]
        d = _distance(c, target_regions(names, c.get("part", ""), c.get("region", "")))
        if d is not None:
            by_object.setdefault(c["object"], []).append((c["id"], d))
    worst = None
    for obj, ds in by_object.items():
        nearest = min(d for _, d in ds)
        if nearest > DRIFT_M and (worst is None or nearest > worst[1]):
            worst = ("+".join(cid for cid, _ in ds), nearest)
    return worst


PROGRAM_CAUSE = {"SEGMENTATION": "segmentation", "EXTRACTION": "extraction", "REFINEMENT": "refinement",
                 "CONTROLLER": "controller", "TRACKING": "tracking", "OTHER": "other",
                 # a precondition false for its patience: the object is not where the hand holds it (slip, drop)
                 "PRECONDITION": "other",
                 # every subtask succeeded, a fresh view showed the end state not reached (tipped, slid off)
                 "END_STATE": "other"}
_LAST = re.compile(r"last failure: subtask \d+: ([A-Z_]+):")


def classify(record: dict) -> tuple[str | None, str]:
    """The failure cause of one episode in the paper's classes (None for a success), and the rule
    that gave it. In order:

    1. the episode crashed: other; it did not end within its limit: controller (no convergence);
    2. the program itself failed a grounding step (SEGMENTATION, EXTRACTION, REFINEMENT): that;
    3. a grounded point missed its target region (`grounding_fault`): extraction or refinement,
       whatever the program noticed later (a wrong point is the earlier cause);
    4. the program noticed the failure: its cause (CONTROLLER, TRACKING, OTHER; a precondition
       failure is other; an exhausted retry budget takes the last failure's cause), except that
       other becomes tracking when `final_drift` finds an object the program's points had lost;
    5. the program said SUCCEEDED (or its cause says nothing): tracking when the program's points
       of an object all ended more than DRIFT_M outside their regions (`final_drift`: the program
       saw the task done where the object was not), else other (physics: the object slipped,
       tipped or moved after the program's check)."""
    if record.get("success"):
        return None, ""
    state = record.get("state", "")
    if state == "CRASHED":
        return "other", f"the episode crashed: {str(record.get('message', ''))[:160]}"
    if state == "TIMEOUT" or record.get("timed_out"):
        return "controller", f"no final state within {record.get('limit_s')} s"
    failure = record.get("failure", "") if state == "FAILED" else ""
    if failure in ("SEGMENTATION", "EXTRACTION", "REFINEMENT"):
        return PROGRAM_CAUSE[failure], f"the program failed: {failure}"
    fault = grounding_fault(record)
    if fault is not None:
        return fault
    drift = final_drift(record)
    noticed, why = None, ""
    if failure == "RETRY_BUDGET":
        m = _LAST.search(record.get("message", ""))
        if m and m.group(1) in PROGRAM_CAUSE:
            noticed, why = PROGRAM_CAUSE[m.group(1)], f"retry budget exhausted, last failure {m.group(1)}"
    elif failure in PROGRAM_CAUSE:
        noticed, why = PROGRAM_CAUSE[failure], f"the program failed: {failure}"
    if noticed == "other" and drift is not None:
        # a missed grasp or a dropped object where the program's points were not on the object (open
        # loop after a disturbance: the constraints stayed where the object had been)
        return "tracking", f"{why}; {drift[0]} believed {100 * drift[1]:.1f} cm outside its region at the end"
    if noticed is not None:
        return noticed, why
    said = "the program said SUCCEEDED" if state == "SUCCEEDED" else f"the program ended {state} {failure}".strip()
    if drift is not None:
        return "tracking", f"{said}; {drift[0]} believed {100 * drift[1]:.1f} cm outside its region at the end"
    return "other", f"{said}; its points were where the objects were: the world did not follow"


# ---------------------------------------------------------------------------
# Aggregation
# ---------------------------------------------------------------------------
def _p50(values) -> float | None:
    v = common.percentile([x for x in values if x is not None], 50)
    return None if v is None else round(v, 2)


def _rate(rs: list[dict]) -> float | None:
    return round(sum(bool(r.get("success")) for r in rs) / len(rs), 4) if rs else None


def slim(record: dict, cause: str | None, rule: str) -> dict:
    keep = ("variant", "setting", "task", "seed", "success", "state", "failure", "wall_s", "process_wall_s",
            "sim_time", "attempts", "disturbance", "load_1min", "date")
    out = {k: record.get(k) for k in keep if k in record}
    clutter = record.get("clutter")
    if clutter is not None:                      # distractors and the arm's touches of each
        out["distractors"] = list(clutter.get("distractors", []))
        out["arm_contacts"] = dict(clutter.get("arm_contacts", {}))
    if record.get("brakes") is not None:        # the simulator's brake counters over the episode
        out["brakes"] = dict(record["brakes"])
    out["message"] = str(record.get("message", ""))[:300]
    out["cause"], out["cause_rule"] = cause, rule
    return out


def aggregate(records: list[dict]) -> dict:
    """The figures of the JSON from a list of compatible episode records."""
    groups: dict[str, dict[str, list[dict]]] = {}
    for r in records:
        groups.setdefault(r["variant"], {}).setdefault(r["setting"], []).append(r)
    order_v = [v for v in VARIANTS if v in groups]
    results, per_task, causes, agree_by = {}, {}, {}, {}
    runs = []
    for v in order_v:
        results[v], per_task[v], causes[v], agree_by[v] = {}, {}, {}, {}
        for s in [s for s in SETTINGS if s in groups[v]]:
            rs = groups[v][s]
            cats = {c: [r for r in rs if CATEGORY.get(r["task"]) == c] for c in ("household", "chemical")}
            cats["overall"] = rs
            results[v][s] = {c: _rate(x) for c, x in cats.items() if x}
            per_task[v][s] = {}
            for t in [t for t in TASKS if any(r["task"] == t for r in rs)]:
                ts = [r for r in rs if r["task"] == t]
                per_task[v][s][t] = {"successes": sum(bool(r.get("success")) for r in ts), "episodes": len(ts),
                                     "wall_s_p50": _p50(r.get("wall_s") for r in ts),
                                     "sim_s_p50": _p50(r.get("sim_time") for r in ts)}
            counts = dict.fromkeys(CAUSES, 0)
            for r in sorted(rs, key=lambda r: (TASKS.index(r["task"]) if r["task"] in TASKS else 99, r["seed"])):
                cause, rule = classify(r)
                if cause is not None:
                    counts[cause] += 1
                runs.append(slim(r, cause, rule))
            causes[v][s] = counts
            agree_by[v][s] = round(sum(_agrees(r) for r in rs) / len(rs), 4)
    n = len(records)
    return {
        "episodes": n,
        "successes": sum(bool(r.get("success")) for r in records),
        "results": results,
        "per_task": per_task,
        "failure_causes": causes,
        "failure_causes_all": failure_total(causes),
        # the program's final state (SUCCEEDED, or anything else) against the simulator's check
        "verdict_agreement": round(sum(_agrees(r) for r in records) / n, 4) if n else None,
        "verdict_agreement_by": agree_by,
        "unnoticed_failures": sum(r.get("state") == "SUCCEEDED" and not r.get("success") for r in records),
        "unclaimed_successes": sum(r.get("state") != "SUCCEEDED" and bool(r.get("success")) for r in records),
        "episode_wall_s_p50": _p50(r.get("process_wall_s", r.get("wall_s")) for r in records),
        **contact_figures(records),
        **controller_figures(records),
        **brake_figures(records),
        "runs": runs,
    }


def contact_figures(records: list[dict]) -> dict:
    """Arm-distractor contacts (the simulator's contact report, counted per touch): the fraction of
    the episodes with distractors in which the arm touched none, and the touches in all. Episodes
    recorded without distractors (a kind scene, an older record) are not counted: None when none had any."""
    with_clutter = [r for r in records if (r.get("clutter") or {}).get("distractors")]
    if not with_clutter:
        return {"contact_free_rate": None, "arm_contacts_total": None, "episodes_with_distractors": 0}
    touches = [sum((r["clutter"].get("arm_contacts") or {}).values()) for r in with_clutter]
    return {"contact_free_rate": round(sum(t == 0 for t in touches) / len(touches), 4),
            "arm_contacts_total": int(sum(touches)), "episodes_with_distractors": len(with_clutter)}


def brake_figures(records: list[dict]) -> dict:
    """Brakes the controller did not ask for (the simulator's counters over each episode, which ends
    before its controller stops): the episodes in which a command's lease lapsed, and the lapses in
    all; and the commands whose deadline passed (the controller sent nothing for 0.12 s of sim time).
    None when no record has the counters."""
    got = [r["brakes"] for r in records if r.get("brakes") is not None]
    if not got:
        return {"episodes_with_lease_lapses": None, "lease_lapses_total": None, "deadline_expiries_total": None}
    return {"episodes_with_lease_lapses": sum(b.get("commands_lapsed", 0) > 0 for b in got),
            "lease_lapses_total": int(sum(b.get("commands_lapsed", 0) for b in got)),
            "deadline_expiries_total": int(sum(b.get("commands_expired", 0) for b in got))}


def controller_figures(records: list[dict]) -> dict:
    """The controller's step time and loop rate while it ran a goal: the median over the episodes of each
    episode's median (`controller` of the episode record, from the controller's status messages); None
    when no record has them (older records)."""
    got = [r["controller"] for r in records if (r.get("controller") or {}).get("running_steps")]
    rates = [c["rate_hz_p50"] for c in got if c.get("rate_hz_p50")]
    return {"controller_step_ms_p50": _p50(c["step_ms_p50"] for c in got) if got else None,
            "controller_step_ms_p90": _p50(c["step_ms_p90"] for c in got) if got else None,
            "controller_rate_hz_p50": _p50(rates) if rates else None}


def failure_total(causes: dict) -> dict:
    """The counts of `failure_causes[variant][setting]` over every variant and setting."""
    total = dict.fromkeys(CAUSES, 0)
    for by_s in causes.values():
        for counts in by_s.values():
            for k, n in counts.items():
                total[k] += n
    return total


def _agrees(r: dict) -> bool:
    return (r.get("state") == "SUCCEEDED") == bool(r.get("success"))


def params_of(records: list[dict], mode_note: str = "") -> dict:
    """`params` of the JSON: the shared run parameters (every record has them, `check_compatible`),
    and what the records span: tasks, seeds, variants, settings, machine load."""
    if not records:
        return {}
    p = run_params(records[0])
    loads = [x for r in records for x in (r.get("load_1min") or []) if x is not None]
    p.update({
        "tasks": [t for t in TASKS if any(r["task"] == t for r in records)],
        "seeds": sorted({int(r["seed"]) for r in records}),
        "variants": [v for v in VARIANTS if any(r["variant"] == v for r in records)],
        "settings": [s for s in SETTINGS if any(r["setting"] == s for r in records)],
        "machine_load": {"load_1min_p50": _p50(loads), "load_1min_max": max(loads) if loads else None,
                         "cpus": records[0].get("cpus")},
    })
    if mode_note:
        p["clock_note"] = mode_note
    return p


def build_result(records: list[dict]) -> dict:
    check_compatible(records)
    commits = sorted({r.get("commit") for r in records if r.get("commit")})
    res = {"bench": "tasks", "commit": commits[0] if len(commits) == 1 else commits or common.git_commit(),
           "code": records[0].get("code") if records else None,
           "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "first_episode": min((r.get("date", "") for r in records), default=None),
           "last_episode": max((r.get("date", "") for r in records), default=None),
           "params": params_of(records)}
    res.update(aggregate(records))
    return res


# ---------------------------------------------------------------------------
# The plot
# ---------------------------------------------------------------------------
def plot(result: dict, path: Path) -> Path:
    """Success per task (top) and per category (bottom), one bar per variant, static and
    disturbance side by side; the paper's static figures marked on the static categories."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"full": "#2b6cb0", "no-refine": "#dd6b20", "open-loop": "#718096"}
    fig, axes = plt.subplots(2, 2, figsize=(15, 9), gridspec_kw={"height_ratios": [3, 2]})
    for col, setting in enumerate(SETTINGS):
        ax_t, ax_c = axes[0][col], axes[1][col]
        variants = [v for v in VARIANTS if setting in result.get("results", {}).get(v, {})]
        width = 0.8 / max(1, len(variants))
        x = np.arange(len(TASKS))
        xc = np.arange(len(CATEGORIES))
        for i, v in enumerate(variants):
            off = (i - (len(variants) - 1) / 2) * width
            pt = result["per_task"].get(v, {}).get(setting, {})
            vals = [pt[t]["successes"] / pt[t]["episodes"] if t in pt else np.nan for t in TASKS]
            ax_t.bar(x + off, vals, width, label=v, color=colors.get(v))
            for xi, t in zip(x, TASKS):
                if t in pt:     # successes/episodes over every bar, so that 0 of n is seen
                    ax_t.text(xi + off, pt[t]["successes"] / pt[t]["episodes"] + 0.01,
                              f"{pt[t]['successes']}/{pt[t]['episodes']}", ha="center", va="bottom", fontsize=6)
            cats = result["results"].get(v, {}).get(setting, {})
            ax_c.bar(xc + off, [cats.get(c, np.nan) for c in CATEGORIES], width, label=v, color=colors.get(v))
            for xi, c in zip(xc, CATEGORIES):
                if c in cats:
                    ax_c.text(xi + off, cats[c] + 0.01, f"{100 * cats[c]:.0f}%", ha="center", va="bottom",
                              fontsize=7)
        ax_t.set_xticks(x, [t.replace("_", " ") for t in TASKS], fontsize=7, rotation=25, ha="right")
        ax_t.set_ylim(0, 1.3)
        ax_t.set_title(f"{setting}: success per task" + ("" if variants else " (not run)"))
        ax_t.set_ylabel("success rate")
        ax_c.set_xticks(xc, CATEGORIES)
        ax_c.set_ylim(0, 1.45)
        ax_c.set_ylabel("success rate")
        ax_c.set_title(f"{setting}: success per category" + ("" if variants else " (not run)"))
        if setting == "static":
            styles = {"ReSem3D (paper)": ("k", "-"), "ReKep (paper)": ("#c53030", "--"),
                      "VoxPoser (paper)": ("#2f855a", ":")}
            for name, (hh, ch) in PAPER_STATIC.items():
                color, ls = styles[name]
                for xi, val in ((0, hh), (1, ch)):
                    ax_c.hlines(val, xi - 0.45, xi + 0.45, colors=color, linestyles=ls, linewidth=1.5,
                                label=f"{name}: {100 * hh:.1f}% / {100 * ch:.1f}%" if xi == 0 else None)
        for ax in (ax_t, ax_c):
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=7, loc="upper center", ncol=3, frameon=False)
    p = result.get("params", {})
    fig.suptitle(f"resem3d bench tasks, {result.get('commit')} ({result.get('date')}): {result.get('episodes')} "
                 f"episodes, seeds {p.get('seeds')}, planner {p.get('planner')}, vision {p.get('vision')}, "
                 f"grasp {p.get('grasp')}, arm visible {p.get('arm_visible')}, depth noise {p.get('depth_noise')}",
                 fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write_outputs(records: list[dict], out: Path, *, with_plot: bool = True) -> dict:
    result = build_result(records)
    common.write(result, str(out))
    if with_plot and records:
        plot(result, out.with_suffix(".png"))
    return result


# ---------------------------------------------------------------------------
# Running episodes
# ---------------------------------------------------------------------------
REPO_ROOT = Path(__file__).resolve().parents[2]

# Runs the episode module from a snapshot directory: the editable install's finder (loaded at start
# by its .pth) maps resem3d.* to the working tree; its maps are pointed at the snapshot first.
_BOOT = """
import runpy, sys
snap = sys.argv.pop(1)
finders = [m for n, m in list(sys.modules.items()) if n.startswith("__editable___resem3d") and hasattr(m, "MAPPING")]
if not finders:
    raise SystemExit("the editable install's finder of resem3d is not loaded: cannot run from a snapshot")
f = finders[0]
root = f.MAPPING["resem3d"].rsplit("/", 1)[0]
for k, v in f.MAPPING.items():
    f.MAPPING[k] = snap + v[len(root):] if v.startswith(root) else v
for k, vs in f.NAMESPACES.items():
    f.NAMESPACES[k] = [snap + v[len(root):] if v.startswith(root) else v for v in vs]
import resem3d, resem3d.reasoner
assert resem3d.__file__.startswith(snap) and resem3d.reasoner.__file__.startswith(snap), resem3d.__file__
sys.argv[0] = "resem3d.reasoner.episode"
runpy.run_module("resem3d.reasoner.episode", run_name="__main__", alter_sys=True)
"""


def snapshot(rev: str = "HEAD") -> tuple[Path, str]:
    """A clean export of `rev`'s tree (`git archive`) under the temporary directory, made once per
    commit: episodes run from it, so edits in the working tree during a long run (other people's,
    or yours) change nothing that runs. Returns (directory, short commit)."""
    import tempfile

    sha = _git("rev-parse", "--short=7", f"{rev}^{{commit}}").strip()
    target = Path(tempfile.gettempdir()) / f"resem3d-bench-{sha}"
    if not target.is_dir():
        tmp = Path(tempfile.mkdtemp(prefix=f"resem3d-bench-{sha}-"))
        archive = subprocess.run(["git", "archive", sha], capture_output=True, check=True, cwd=REPO_ROOT).stdout
        subprocess.run(["tar", "-x", "-C", str(tmp)], input=archive, check=True)
        try:
            tmp.rename(target)
        except OSError:     # made meanwhile by another run
            pass
    return target, sha


def episode_env() -> dict:
    """The episode's environment: a snapshot has no .cache, so the software Vulkan driver is found
    where the working tree's setup put it."""
    env = dict(os.environ)
    vk = REPO_ROOT / ".cache" / "vulkan"
    if "RESEM3D_VULKAN_DIR" not in env and "RESEM3D_VULKAN_ICD" not in env and vk.is_dir():
        env["RESEM3D_VULKAN_DIR"] = str(vk)
    return env


# The old kind scene, an explicit option (`--kind-scene`), never the default: the arm not drawn, no
# depth noise, no distractors. The realistic simulator defaults run otherwise.
KIND_SCENE = ("robot_visuals=none", "depth_noise=false", "distractors=0,0")


def episode_command(variant: str, setting: str, task: str, seed: int, limit_s: float, mode: str,
                    robot: str, snapshot_dir: Path | None = None, sim: tuple[str, ...] = (),
                    ctl: tuple[str, ...] = ()) -> list[str]:
    head = ([sys.executable, "-c", _BOOT, str(snapshot_dir)] if snapshot_dir is not None
            else [sys.executable, "-m", "resem3d.reasoner.episode"])
    cmd = [*head, task, "--seed", str(seed), "--limit", str(limit_s),
           "--mode", mode, "--robot", robot, "--option", f"setting={setting}"]
    for k, v in VARIANTS[variant].options:
        cmd += ["--option", f"{k}={v}"]
    for pair in sim:
        cmd += ["--sim", pair]
    for pair in ctl:
        cmd += ["--ctl", pair]
    return cmd


def run_one(variant: str, setting: str, task: str, seed: int, *, limit_s: float, mode: str = "realtime",
            robot: str = "panda", commit: str = "", code: str = "", snapshot_dir: Path | None = None,
            sim: tuple[str, ...] = (), ctl: tuple[str, ...] = ()) -> dict:
    """One episode in its own process; its record (what the episode printed as JSON on its last
    line, or a CRASHED / TIMEOUT record) with the key, the harness's settings and the load."""
    load_before = os.getloadavg()[0]
    cmd = episode_command(variant, setting, task, seed, limit_s, mode, robot, snapshot_dir, sim, ctl)
    t0 = time.monotonic()
    base = {"variant": variant, "setting": setting, "task": task, "seed": seed, "robot": robot, "mode": mode,
            "limit_s": limit_s, "commit": commit, "code": code, "cpus": os.cpu_count(),
            "source": str(snapshot_dir) if snapshot_dir is not None else "working tree",
            "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=limit_s + 180, env=episode_env(),
                              cwd=snapshot_dir)
    except subprocess.TimeoutExpired:
        out = {"success": False, "state": "TIMEOUT", "message": f"the episode process ran past {limit_s + 180} s"}
    else:
        for line in reversed(proc.stdout.strip().splitlines()):
            try:
                out = json.loads(line)
                if isinstance(out, dict):
                    break
            except json.JSONDecodeError:
                continue
        else:
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
            out = {"success": False, "state": "CRASHED", "message": tail[0][:300]}
    out = {**out, **base, "process_wall_s": round(time.monotonic() - t0, 1),
           "load_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)]}
    out.setdefault("wall_s", out["process_wall_s"])
    return out


def run_plan(todo: list[tuple[str, str, str, int]], existing: list[dict], writer: RecordWriter, *, limit_s: float,
             mode: str, robot: str, commit: str, code: str = "", snapshot_dir: Path | None = None,
             jobs: int = 1, runner=None, progress=True, sim: tuple[str, ...] = (),
             ctl: tuple[str, ...] = ()) -> list[dict]:
    """Run `todo`, appending each record as it ends; a record whose fingerprint differs from the
    file's stops the run (MergeRefused) without being written. Returns every record."""
    from tqdm import tqdm

    runner = runner or run_one
    records = list(existing)
    ok = sum(bool(r.get("success")) for r in records)
    bar = tqdm(total=len(todo), disable=not progress, unit="ep", dynamic_ncols=True)

    def show(key, running: bool) -> None:
        v, s, t, seed = key
        done = bar.n + len(existing)
        rate = f"{ok}/{done} ({100 * ok / done:.0f}%)" if done else "-"
        bar.set_description(f"{v}/{s} {t} seed {seed}" if running else "tasks")
        bar.set_postfix_str(f"success {rate}")

    def finish(r: dict) -> None:
        nonlocal ok
        try:
            check_compatible(records + [r])
        except MergeRefused as exc:
            raise MergeRefused(f"{'/'.join(map(str, key_of(r)))} ran with other parameters than "
                               f"{writer.path}'s records: {exc}") from None
        writer.append(r)
        records.append(r)
        ok += bool(r.get("success"))
        cause, rule = classify(r)
        bar.write(f"{r['variant']}/{r['setting']} {r['task']} seed {r['seed']}: "
                  f"{'success' if r.get('success') else 'failure'} ({r.get('state')}, {r.get('wall_s')} s"
                  f"{', ' + cause + ': ' + rule[:100] if cause else ''})")
        bar.update(1)

    kwargs = dict(limit_s=limit_s, mode=mode, robot=robot, commit=commit, code=code)
    if snapshot_dir is not None:
        kwargs["snapshot_dir"] = snapshot_dir
    if sim:
        kwargs["sim"] = tuple(sim)
    if ctl:
        kwargs["ctl"] = tuple(ctl)
    try:
        if jobs <= 1:
            for key in todo:
                show(key, True)
                finish(runner(*key, **kwargs))
                show(key, False)
        else:
            with ThreadPoolExecutor(max_workers=jobs) as pool:
                futures = {pool.submit(runner, *key, **kwargs): key for key in todo}
                for fut in as_completed(futures):
                    finish(fut.result())
                    show(futures[fut], True)
    finally:
        bar.close()
    return records


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="resem3d bench tasks", description=__doc__.split("\n\n")[0])
    parser.add_argument("--variants", default=",".join(VARIANTS), help="full, no-refine, open-loop")
    parser.add_argument("--settings", default=",".join(SETTINGS), help="static, disturbance")
    parser.add_argument("--tasks", default=",".join(TASKS))
    parser.add_argument("--seeds", default="0-9", help="e.g. 0-9 or 0,3,5-7 (0-9 are the measuring seeds)")
    parser.add_argument("--robot", default="panda", choices=("panda", "ur5e"))
    parser.add_argument("--limit", type=float, default=200.0, help="wall seconds per episode")
    parser.add_argument("--mode", default="realtime", choices=("realtime", "lockstep"),
                        help="the simulator's clock (see the module's docstring)")
    parser.add_argument("--jobs", type=int, default=1, help="episodes in parallel")
    parser.add_argument("--quick", action="store_true", help="seed 0, static, full: 10 episodes")
    parser.add_argument("--fresh", action="store_true", help="set the records file aside and start over")
    parser.add_argument("--merge", nargs="+", metavar="JSONL",
                        help="merge these records files into --out (refused unless they share the loop's code "
                             "digest and every resolved parameter); runs no episode")
    parser.add_argument("--rev", default="HEAD",
                        help="the commit whose code the episodes run (a clean export of it; default HEAD)")
    parser.add_argument("--live", action="store_true",
                        help="run the working tree as it is instead (uncommitted changes count in the code digest)")
    parser.add_argument("--no-plot", action="store_true")
    parser.add_argument("--kind-scene", action="store_true",
                        help="the old kind scene (arm not drawn, no depth noise, no distractors); an explicit "
                             "option, recorded in params, never the default")
    parser.add_argument("--controller", action="append", default=[], metavar="KEY=VALUE",
                        help="a controller setting for every episode, e.g. scene_weight=0 (no collision term); "
                             "recorded in params through each episode's resolved configuration")
    parser.add_argument("--out", default=str(common.RESULTS_DIR / "tasks.json"))
    args = parser.parse_args(argv)
    out = Path(args.out)
    rec_path = records_path(out)
    try:
        if args.merge:
            try:
                return _merge(args.merge, out, rec_path, not args.no_plot)
            except MergeRefused as exc:
                print(f"merge refused: {exc}", file=sys.stderr)
                return 2
        variants = list(QUICK["variants"]) if args.quick else _names(args.variants, VARIANTS, "variant")
        settings = list(QUICK["settings"]) if args.quick else _names(args.settings, SETTINGS, "setting")
        tasks = _names(args.tasks, TASKS, "task")
        seeds = list(QUICK["seeds"]) if args.quick else parse_seeds(args.seeds)
    except (ValueError, MergeRefused) as exc:
        parser.error(str(exc))
    if args.jobs < 1:
        parser.error("--jobs must be at least 1")
    todo = plan(variants, settings, tasks, seeds)
    if not todo:
        parser.error(f"nothing to run: variants {variants} run in the settings "
                     f"{ {v: VARIANTS[v].settings for v in variants} }, not in {settings}")
    if args.live:
        snap, commit, code = None, common.git_commit(), code_fingerprint()
    else:
        try:
            snap, commit = snapshot(args.rev)
        except (OSError, subprocess.SubprocessError) as exc:
            parser.error(f"--rev {args.rev}: cannot export it ({exc})")
        code = code_fingerprint(commit, with_changes=False)
    if args.fresh and rec_path.exists():
        aside = rec_path.with_suffix(f".{time.strftime('%Y%m%dT%H%M%S')}.jsonl")
        rec_path.rename(aside)
        print(f"set {rec_path} aside as {aside}")
    existing = load_records(rec_path)
    try:
        check_compatible(existing)
    except MergeRefused as exc:
        print(f"{rec_path}: {exc}", file=sys.stderr)
        return 2
    if existing:
        wanted = {"code": code, "simulator.robot": args.robot, "limit_s": args.limit, "simulator.mode": args.mode}
        have = fingerprint(existing[0])
        diff = [f"{k}: {have.get(k)!r} in the file vs {v!r} now" for k, v in wanted.items()
                if k in have and have.get(k) != v]
        if diff:
            print(f"{rec_path} holds {len(existing)} episodes of another run ({'; '.join(diff)}); "
                  f"resume them with --rev {existing[-1].get('commit', '?').removesuffix('-dirty')} (and their "
                  "settings), pass --fresh to set the file aside and start over, or --out another path",
                  file=sys.stderr)
            return 2
    done = {key_of(r) for r in existing}
    todo = [k for k in todo if k not in done]
    print(f"{len(done & set(plan(variants, settings, tasks, seeds)))} of the plan's episodes already in {rec_path}; "
          f"{len(todo)} to run (commit {commit}, code {code}, from {snap or 'the working tree'}, {args.mode}, "
          f"jobs {args.jobs})", flush=True)
    records = existing
    import signal

    if threading.current_thread() is threading.main_thread():   # a kill writes the JSON of what ran
        signal.signal(signal.SIGTERM, _interrupt)
    try:
        records = run_plan(todo, existing, RecordWriter(rec_path), limit_s=args.limit, mode=args.mode,
                           robot=args.robot, commit=commit, code=code, snapshot_dir=snap, jobs=args.jobs,
                           sim=KIND_SCENE if args.kind_scene else (), ctl=tuple(args.controller))
    except MergeRefused as exc:
        print(f"stopped: {exc}", file=sys.stderr)
        records = load_records(rec_path)
        _report(write_outputs(records, out, with_plot=not args.no_plot), out)
        return 2
    except KeyboardInterrupt:
        records = load_records(rec_path)
        print(f"interrupted: {len(records)} episodes in {rec_path}; the same command resumes", file=sys.stderr)
        if records:
            _report(write_outputs(records, out, with_plot=not args.no_plot), out)
        return 130
    _report(write_outputs(records, out, with_plot=not args.no_plot), out)
    return 0


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def _merge(paths: list[str], out: Path, rec_path: Path, with_plot: bool) -> int:
    records, sources = [], []
    for p in paths:
        rs = load_records(Path(p))
        if not rs:
            raise MergeRefused(f"{p} holds no records")
        records += rs
        sources += [f"{p}:{i + 1}" for i in range(len(rs))]
    check_compatible(records, sources)
    if rec_path.exists() and rec_path.resolve() not in {Path(p).resolve() for p in paths}:
        raise MergeRefused(f"{rec_path} exists and is not one of the merged files: merge into another --out")
    tmp = rec_path.with_suffix(".jsonl.tmp")
    tmp.write_text("".join(json.dumps(r, separators=(",", ":")) + "\n" for r in records))
    tmp.replace(rec_path)
    _report(write_outputs(records, out, with_plot=with_plot), out)
    return 0


def _report(result: dict, out: Path) -> None:
    rows = []
    for v, by_s in result.get("results", {}).items():
        for s, cats in by_s.items():
            rows.append((f"{v} / {s}", "  ".join(f"{c} {100 * x:.0f}%" for c, x in cats.items())))
            counts = result["failure_causes"][v][s]
            rows.append((f"{v} / {s} failures", ", ".join(f"{k} {n}" for k, n in counts.items() if n) or "none"))
    rows += [("episodes", result.get("episodes")), ("verdict_agreement", result.get("verdict_agreement")),
             ("episode_wall_s_p50", result.get("episode_wall_s_p50")),
             ("contact_free_rate (arm-distractor)", result.get("contact_free_rate"))]
    if rows:
        common.print_table(rows)
    p50 = result.get("episode_wall_s_p50")
    if p50:
        n = len(plan(list(VARIANTS), list(SETTINGS), list(TASKS), list(DEFAULT_SEEDS)))
        print(f"at {p50:.0f} s an episode, the whole benchmark ({n} episodes) takes about {n * p50 / 3600:.1f} h "
              "with --jobs 1")
    print(f"wrote {out}" + (f", {out.with_suffix('.png')}" if out.with_suffix(".png").exists() else "")
          + f", {records_path(out)}")


if __name__ == "__main__":
    sys.exit(main())
