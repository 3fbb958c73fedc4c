"""The task benchmark's own logic without the simulator: the plan, records and resume, merging and
its refusal, failure causes, aggregation, params and the plot (episodes are faked records)."""

import json

import numpy as np
import pytest

from resem3d.bench import tasks as T

EYE = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]


def box(name, center, half=(0.01, 0.01, 0.01), rotation=EYE):
    return {"name": name, "center": list(center), "rotation": rotation, "half": list(half)}


def config(**sim):
    s = {"robot": "panda", "robot_visuals": "none", "depth_noise": False, "glass_holes": False, "grasp": "assisted",
         "mode": "realtime", "physics_hz": 240.0, "control_hz": 20.0, "camera_hz": 10.0, "cameras": ["front"],
         "width": 640, "height": 480}
    s.update(sim)
    return {"simulator": s, "reasoner": {"planner": "template", "vision": "oracle", "positional_method": "circle"},
            "perception": {"segmenter": "embedded", "tracker": "lk"},
            "controller": {"samples": 512, "horizon": 16, "trigger": "rate"}}


def rec(task="mug_to_plate", seed=0, variant="full", setting="static", success=True, state="SUCCEEDED",
        failure="", commit="abc1234", groundings=(), final=None, **kw):
    r = {"variant": variant, "setting": setting, "task": task, "seed": seed, "success": success, "state": state,
         "failure": failure, "message": kw.pop("message", ""), "wall_s": kw.pop("wall_s", 20.0),
         "process_wall_s": kw.pop("process_wall_s", 40.0), "sim_time": kw.pop("sim_time", 12.0), "attempts": 9,
         "commit": commit, "robot": "panda", "mode": "realtime", "limit_s": 200.0, "load_1min": [1.0, 2.0],
         "cpus": 2, "date": "2026-12-17T09:00:00Z", "config": kw.pop("config", config()),
         "groundings": list(groundings), "final": final or {"constraints": [], "held": "", "check": {}}}
    r.update(kw)
    return r


HANDLE = box("handle", (0.5, 0.0, 0.05), (0.016, 0.008, 0.028))
BODY = box("body", (0.55, 0.0, 0.045), (0.04, 0.04, 0.045))


def grounded(cid="mug/handle", position=(0.5, 0.0, 0.078), part="handle", region="handle", kind="region",
             regions=(HANDLE, BODY), t=3.5):
    return {"sim_time": t, "id": cid, "object": cid.split("/")[0], "part": part, "region": region, "kind": kind,
            "frame_id": "1", "position": list(position), "regions": list(regions)}


# -- the plan ---------------------------------------------------------------------
def test_seeds_parse_ranges_and_lists():
    assert T.parse_seeds("0-9") == list(range(10))
    assert T.parse_seeds("0,2,5-7,2") == [0, 2, 5, 6, 7]
    for bad in ("", "a", "5-3", "-1"):
        with pytest.raises(ValueError):
            T.parse_seeds(bad)


def test_the_whole_plan_is_400_episodes_with_each_ablation_in_its_setting():
    full = T.plan(list(T.VARIANTS), list(T.SETTINGS), list(T.TASKS), T.parse_seeds("0-9"))
    assert len(full) == 400 and len(set(full)) == 400
    combos = {(v, s) for v, s, _, _ in full}
    assert combos == {("full", "static"), ("full", "disturbance"), ("no-refine", "static"),
                      ("open-loop", "disturbance")}
    # seed by seed: the first ten episodes are the ten tasks on seed 0
    assert [(t, seed) for _, _, t, seed in full[:10]] == [(t, 0) for t in T.TASKS]
    assert T.plan(["no-refine"], ["disturbance"], list(T.TASKS), [0]) == []


def test_episode_command_carries_the_ablation_switches():
    cmd = T.episode_command("open-loop", "disturbance", "stir_beaker", 4, 200.0, "lockstep", "panda")
    assert cmd[cmd.index("--seed") + 1] == "4" and cmd[cmd.index("--mode") + 1] == "lockstep"
    opts = [cmd[i + 1] for i, a in enumerate(cmd) if a == "--option"]
    assert opts == ["setting=disturbance", "closed_loop=false"]
    cmd = T.episode_command("no-refine", "static", "stir_beaker", 4, 200.0, "realtime", "panda")
    assert [cmd[i + 1] for i, a in enumerate(cmd) if a == "--option"] == ["setting=static", "refine=false"]
    assert "--sim" not in cmd                      # realistic simulator defaults unless asked
    cmd = T.episode_command("full", "static", "stir_beaker", 4, 200.0, "realtime", "panda", sim=T.KIND_SCENE)
    assert [cmd[i + 1] for i, a in enumerate(cmd) if a == "--sim"] == list(T.KIND_SCENE)
    assert "--ctl" not in cmd
    cmd = T.episode_command("full", "static", "stir_beaker", 4, 200.0, "realtime", "panda", ctl=("scene_weight=30",))
    assert [cmd[i + 1] for i, a in enumerate(cmd) if a == "--ctl"] == ["scene_weight=30"]
    # the controller's collision weight is one of the run's parameters (records of two weights do not merge)
    assert T.run_params({"config": {"controller": {"scene_weight": 30.0}}})["scene_weight"] == 30.0


def test_a_crashed_episode_process_gives_a_crashed_record(monkeypatch):
    import subprocess

    monkeypatch.setattr(T.subprocess, "run", lambda cmd, **kw: subprocess.CompletedProcess(
        cmd, 1, stdout="starting\n", stderr="Traceback ...\nValueError: boom\n"))
    r = T.run_one("full", "static", "mug_to_plate", 3, limit_s=10.0, commit="abc")
    assert r["state"] == "CRASHED" and not r["success"] and "boom" in r["message"] and r["seed"] == 3
    assert r["variant"] == "full" and r["commit"] == "abc" and "process_wall_s" in r
    assert T.classify(r)[0] == "other"


# -- records, resume, merge ----------------------------------------------------------
def test_records_survive_a_cut_off_last_line(tmp_path):
    path = tmp_path / "tasks.jsonl"
    w = T.RecordWriter(path)
    w.append(rec(seed=0))
    with path.open("a") as f:
        f.write('{"variant": "full", "sett')      # the process was killed mid-write
    assert [r["seed"] for r in T.load_records(path)] == [0]
    T.RecordWriter(path).append(rec(seed=1))      # the next writer ends the broken line first
    assert [r["seed"] for r in T.load_records(path)] == [0, 1]   # the broken line is skipped
    assert len(path.read_text().splitlines()) == 3


def test_merge_refuses_other_parameters_naming_them(tmp_path, capsys):
    a, b = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    T.RecordWriter(a).append(rec(seed=0))
    T.RecordWriter(b).append(rec(seed=1, config=config(depth_noise=True, robot_visuals="full")))
    assert T.main(["--merge", str(a), str(b), "--out", str(tmp_path / "m.json"), "--no-plot"]) == 2
    assert not (tmp_path / "m.json").exists() and not (tmp_path / "m.jsonl").exists()
    text = capsys.readouterr().err
    assert "merge refused" in text and "b.jsonl:1" in text
    assert "simulator.depth_noise: False vs True" in text and "simulator.robot_visuals: 'none' vs 'full'" in text
    T.RecordWriter(b).append(rec(seed=2, commit="fff0000"))
    with pytest.raises(T.MergeRefused, match="code: 'commit abc1234' vs 'commit fff0000'"):
        T.check_compatible(T.load_records(a) + T.load_records(b)[1:])
    tuned = {**config(), "templates": {"stir_deg": 1500.0}}
    with pytest.raises(T.MergeRefused, match=r"templates.stir_deg: 1300.0 vs 1500.0"):
        T.check_compatible([rec(seed=0, config={**config(), "templates": {"stir_deg": 1300.0}}),
                            rec(seed=1, config=tuned)])
    with pytest.raises(T.MergeRefused, match="appears twice"):
        T.check_compatible([rec(seed=0), rec(seed=0)])


def test_merge_of_compatible_parts_writes_one_results_file(tmp_path):
    a, b = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    T.RecordWriter(a).append(rec(seed=0))
    T.RecordWriter(b).append(rec(seed=0, setting="disturbance", success=False, state="FAILED", failure="TRACKING"))
    # a crashed episode reports no configuration: only the harness's part of the fingerprint is compared
    T.RecordWriter(b).append({**rec(seed=1, success=False, state="CRASHED"), "config": None})
    out = tmp_path / "m.json"
    assert T.main(["--merge", str(a), str(b), "--out", str(out), "--no-plot"]) == 0
    data = json.loads(out.read_text())
    assert data["episodes"] == 3 and data["commit"] == "abc1234"
    assert data["results"]["full"]["static"]["overall"] == 0.5
    assert data["failure_causes"]["full"]["disturbance"]["tracking"] == 1
    assert len(T.load_records(out.with_suffix(".jsonl"))) == 3


def fake_runner(outcomes, calls):
    def run(variant, setting, task, seed, *, limit_s, mode, robot, commit, code, snapshot_dir=None):
        calls.append((variant, setting, task, seed))
        ok = outcomes.get((task, seed), True)
        return rec(task, seed, variant, setting, success=ok, state="SUCCEEDED" if ok else "FAILED",
                   failure="" if ok else "CONTROLLER", commit=commit, code=code, limit_s=limit_s)
    return run


def test_an_interrupted_run_resumes_where_it_stopped(monkeypatch, tmp_path):
    monkeypatch.setattr(T, "snapshot", lambda rev="HEAD": (tmp_path, "abc1234"))
    monkeypatch.setattr(T, "code_fingerprint", lambda *a, **k: "c0de")
    calls = []
    run = fake_runner({("open_drawer", 0): False}, calls)
    n = {"left": 3}

    def interrupted(*a, **kw):
        if n["left"] == 0:
            raise KeyboardInterrupt
        n["left"] -= 1
        return run(*a, **kw)

    monkeypatch.setattr(T, "run_one", interrupted)
    out = tmp_path / "tasks.json"
    args = ["--quick", "--out", str(out), "--no-plot"]
    assert T.main(args) == 130
    assert len(T.load_records(out.with_suffix(".jsonl"))) == 3
    assert json.loads(out.read_text())["episodes"] == 3          # the JSON of what was measured
    monkeypatch.setattr(T, "run_one", run)
    assert T.main(args) == 0
    assert len(calls) == 10 and len(set(calls)) == 10            # every episode ran once
    data = json.loads(out.read_text())
    assert data["episodes"] == 10 and data["per_task"]["full"]["static"]["open_drawer"]["successes"] == 0
    assert data["results"]["full"]["static"] == {"household": 0.75, "chemical": 1.0, "overall": 0.9}
    assert T.main(args) == 0 and len(calls) == 10                # nothing left to run


def test_a_run_refuses_a_records_file_of_another_commit(monkeypatch, tmp_path, capsys):
    out = tmp_path / "tasks.json"
    T.RecordWriter(out.with_suffix(".jsonl")).append(rec(commit="old0000"))
    monkeypatch.setattr(T, "snapshot", lambda rev="HEAD": (tmp_path, "new1111"))
    monkeypatch.setattr(T, "code_fingerprint", lambda *a, **k: "c0de")
    calls = []
    monkeypatch.setattr(T, "run_one", fake_runner({}, calls))
    assert T.main(["--quick", "--out", str(out), "--no-plot"]) == 2
    assert "code: 'commit old0000' in the file vs 'c0de' now" in capsys.readouterr().err and not calls
    assert T.main(["--quick", "--out", str(out), "--no-plot", "--fresh"]) == 0 and len(calls) == 10
    assert list(tmp_path.glob("tasks.*.jsonl"))                  # the old file was set aside, not deleted


def test_an_episode_with_other_resolved_parameters_stops_the_run(monkeypatch, tmp_path):
    monkeypatch.setattr(T, "snapshot", lambda rev="HEAD": (tmp_path, "abc1234"))
    monkeypatch.setattr(T, "code_fingerprint", lambda *a, **k: "c0de")
    seq = iter([config(), config(depth_noise=True)])
    monkeypatch.setattr(T, "run_one", lambda v, s, t, seed, **kw: rec(t, seed, v, s, config=next(seq),
                                                                        commit="abc1234"))
    out = tmp_path / "tasks.json"
    assert T.main(["--tasks", "mug_to_plate", "--seeds", "0-1", "--variants", "full", "--settings", "static",
                   "--out", str(out), "--no-plot"]) == 2
    assert len(T.load_records(out.with_suffix(".jsonl"))) == 1   # the odd record was not written


def test_parallel_jobs_run_every_episode(monkeypatch, tmp_path):
    monkeypatch.setattr(T, "snapshot", lambda rev="HEAD": (tmp_path, "abc1234"))
    monkeypatch.setattr(T, "code_fingerprint", lambda *a, **k: "c0de")
    calls = []
    monkeypatch.setattr(T, "run_one", fake_runner({}, calls))
    out = tmp_path / "tasks.json"
    assert T.main(["--quick", "--jobs", "3", "--out", str(out), "--no-plot"]) == 0
    assert sorted(calls) == sorted(T.plan(["full"], ["static"], list(T.TASKS), [0]))


def test_unknown_names_are_refused(capsys):
    with pytest.raises(SystemExit):
        T.main(["--tasks", "make_coffee"])
    assert "unknown task(s) ['make_coffee']" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        T.main(["--variants", "no-refine", "--settings", "disturbance"])
    assert "nothing to run" in capsys.readouterr().err


# -- failure causes -----------------------------------------------------------------
def test_box_distance_and_target_regions():
    rot = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]      # box axes turned 90 deg about z
    assert T.box_distance([0.0, 0.0, 0.0], [0, 0, 0], rot, [0.1, 0.01, 0.01]) == 0.0
    assert T.box_distance([0.05, 0.0, 0.0], [0, 0, 0], rot, [0.1, 0.01, 0.01]) == pytest.approx(0.04)
    names = ["lever_top", "slot", "hole_0", "hole_1", "body", "opening"]
    assert T.target_regions(names, "lever", "top") == ["lever_top"]
    assert T.target_regions(names, "hole", "") == ["hole_0", "hole_1"]
    assert T.target_regions(names, "", "opening") == ["opening"]
    assert T.target_regions(names, "", "") == ["body"]
    assert T.target_regions(["end", "cap"], "", "") == []            # nothing to judge


def test_classification_rules_in_order():
    assert T.classify(rec()) == (None, "")
    assert T.classify(rec(success=False, state="CRASHED"))[0] == "other"
    assert T.classify(rec(success=False, state="RUNNING", timed_out=True))[0] == "controller"
    assert T.classify(rec(success=False, state="FAILED", failure="SEGMENTATION"))[0] == "segmentation"
    # a refined point 3 cm off the handle but on the mug: refinement, whatever the program said next
    off = grounded(position=(0.54, 0.0, 0.085))
    cause, why = T.classify(rec(success=False, state="FAILED", failure="CONTROLLER", groundings=[off]))
    assert cause == "refinement" and "mug/handle" in why and "handle" in why
    # ... off every region of the mug: the wrong part or object was chosen
    far = grounded(position=(0.2, 0.3, 0.05))
    assert T.classify(rec(success=False, state="SUCCEEDED", groundings=[far]))[0] == "extraction"
    # an object without a body region: a point off its end is a refinement miss (the no-refine pen's
    # part-level point in its middle, measured), not a wrong object
    pen = grounded("pen/end", position=(0.5, 0.0, 0.06), part="", region="end", kind="part",
                   regions=(box("end", (0.5, 0.0, 0.008)), box("cap", (0.5, 0.0, 0.118))))
    assert T.classify(rec(success=False, state="SUCCEEDED", groundings=[pen]))[0] == "refinement"
    # a part-level point off its part
    part = grounded("mug/body", position=(0.7, 0.0, 0.05), part="", region="", kind="part")
    assert T.classify(rec(success=False, state="FAILED", failure="OTHER", groundings=[part]))[0] == "extraction"
    good = [grounded(), grounded("mug/body", position=(0.55, 0.0, 0.08), part="", region="", kind="part")]
    assert T.classify(rec(success=False, state="FAILED", failure="TRACKING", groundings=good))[0] == "tracking"
    assert T.classify(rec(success=False, state="FAILED", failure="PRECONDITION", groundings=good))[0] == "other"
    budget = "retry budget exhausted: subtask 2 was tried 4 times; last failure: subtask 2: CONTROLLER: timeout"
    assert T.classify(rec(success=False, state="FAILED", failure="RETRY_BUDGET", message=budget,
                          groundings=good))[0] == "controller"


def test_an_unnoticed_failure_gets_a_cause_from_the_record():
    good = [grounded()]
    moved = box("handle", (0.5, 0.2, 0.05), (0.016, 0.008, 0.028))
    believed_there = {"constraints": [{"id": "mug/handle", "object": "mug", "part": "handle", "region": "handle",
                                       "kind": "region", "position": [0.5, 0.2, 0.06], "regions": [moved]}]}
    cause, why = T.classify(rec(success=False, state="SUCCEEDED", groundings=good, final=believed_there))
    assert cause == "other" and "said SUCCEEDED" in why
    believed_elsewhere = json.loads(json.dumps(believed_there))
    believed_elsewhere["constraints"][0]["position"] = [0.5, 0.0, 0.06]   # where it was, not where it is
    cause, why = T.classify(rec(success=False, state="SUCCEEDED", groundings=good, final=believed_elsewhere))
    assert cause == "tracking" and "mug/handle" in why


# -- aggregation, params, plot ---------------------------------------------------------
def records_for_aggregation():
    rs = [rec("mug_to_plate", s, wall_s=10.0 + s, sim_time=5.0 + s) for s in range(2)]
    rs += [rec("stir_beaker", 0), rec("stir_beaker", 1, success=False, state="SUCCEEDED")]
    rs += [rec("stir_beaker", 0, "open-loop", "disturbance", success=False, state="FAILED", failure="TRACKING"),
           rec("stir_beaker", 0, "no-refine", "static", success=True, state="FAILED", failure="CONTROLLER")]
    return rs


def test_aggregate_rates_causes_and_verdicts():
    res = T.build_result(records_for_aggregation())
    assert res["results"]["full"]["static"] == {"household": 1.0, "chemical": 0.5, "overall": 0.75}
    assert res["results"]["open-loop"]["disturbance"] == {"chemical": 0.0, "overall": 0.0}
    mug = res["per_task"]["full"]["static"]["mug_to_plate"]
    assert mug == {"successes": 2, "episodes": 2, "wall_s_p50": 10.5, "sim_s_p50": 5.5}
    assert res["failure_causes"]["full"]["static"] == {**dict.fromkeys(T.CAUSES, 0), "other": 1}
    assert res["failure_causes"]["open-loop"]["disturbance"]["tracking"] == 1
    assert sum(res["failure_causes_all"].values()) == 2
    # 6 episodes: the unnoticed failure and the unclaimed success disagree
    assert res["verdict_agreement"] == round(4 / 6, 4)
    assert res["unnoticed_failures"] == 1 and res["unclaimed_successes"] == 1
    assert res["episode_wall_s_p50"] == 40.0
    assert all(r["cause"] for r in res["runs"] if not r["success"]) and len(res["runs"]) == 6
    assert not any("groundings" in r for r in res["runs"])
    assert res["contact_free_rate"] is None and res["episodes_with_distractors"] == 0   # none had any


def test_arm_distractor_contacts_are_counted_over_episodes_with_distractors():
    rs = [rec("mug_to_plate", 0, clutter={"distractors": ["clutter0_vase"], "arm_contacts": {}}),
          rec("mug_to_plate", 1, clutter={"distractors": ["clutter0_vase", "clutter1_mug"],
                                          "arm_contacts": {"clutter1_mug": 2, "clutter0_vase": 1}}),
          rec("stir_beaker", 0, clutter={"distractors": [], "arm_contacts": {}}),      # a kind scene
          rec("stir_beaker", 1)]                                                         # an older record
    res = T.build_result(rs)
    assert res["contact_free_rate"] == 0.5 and res["arm_contacts_total"] == 3
    assert res["episodes_with_distractors"] == 2
    run = next(r for r in res["runs"] if r["task"] == "mug_to_plate" and r["seed"] == 1)
    assert run["arm_contacts"] == {"clutter1_mug": 2, "clutter0_vase": 1} and len(run["distractors"]) == 2


def test_params_come_from_the_resolved_configuration():
    rs = [rec(config=config(robot_visuals="full", depth_noise=True, mode="lockstep"), seed=s) for s in (3, 1)]
    p = T.build_result(rs)["params"]
    assert p["arm_visible"] is True and p["depth_noise"] is True and p["lockstep"] is True
    assert p["robot"] == "panda" and p["planner"] == "template" and p["vision"] == "oracle"
    assert p["segmenter"] == "embedded" and p["grasp"] == "assisted" and p["seeds"] == [1, 3]
    assert p["distractors"] is None                  # a record without the setting: not made up
    assert p["machine_load"]["cpus"] == 2 and p["limit_s"] == 200.0
    p = T.build_result([rec(config=config(distractors=3))])["params"]
    assert p["distractors"] == 3


def test_plot_writes_a_png(tmp_path):
    res = T.build_result(records_for_aggregation())
    path = T.plot(res, tmp_path / "tasks.png")
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    # per task and per category, both settings: the image is wide enough for both columns
    import struct

    w, h = struct.unpack(">II", data[16:24])
    assert w >= 1000 and h >= 600
    assert np.isfinite(res["results"]["full"]["static"]["overall"])


def test_one_stale_point_of_an_object_whose_other_point_is_right_is_not_a_lost_object():
    handle = {"id": "mug/handle", "object": "mug", "part": "handle", "region": "handle", "kind": "region",
              "position": [0.5, 0.0, 0.06], "regions": [HANDLE, BODY]}
    body = {"id": "mug/body", "object": "mug", "part": "", "region": "", "kind": "part",
            "position": [0.6, 0.0, 0.3], "regions": [HANDLE, BODY]}             # left on the gripper
    assert T.final_drift(rec(final={"constraints": [handle, body]})) is None
    handle_off = dict(handle, position=[0.5, 0.3, 0.06])
    cids, d = T.final_drift(rec(final={"constraints": [handle_off, body]}))
    assert cids == "mug/handle+mug/body" and d == pytest.approx(np.hypot(0.01, 0.21), abs=1e-4)   # the nearer


def test_code_fingerprint_follows_the_loops_sources_only(monkeypatch, tmp_path):
    import subprocess

    def git(*a):
        subprocess.run(["git", *a], cwd=tmp_path, check=True, capture_output=True)

    git("init", "-q")
    git("config", "user.email", "t@t")
    git("config", "user.name", "t")
    for rel in ("services/reasoner/a.py", "resem3d/bench/b.py", "services/reconstruction/c.py"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text("x = 1\n")
    git("add", ".")
    git("commit", "-qm", "one")
    monkeypatch.chdir(tmp_path)
    first = T.code_fingerprint()
    for rel in ("resem3d/bench/b.py", "services/reconstruction/c.py"):     # a bench or another service
        (tmp_path / rel).write_text("x = 2\n")
    git("commit", "-qam", "two")
    assert T.code_fingerprint() == first
    (tmp_path / "services/reasoner/a.py").write_text("x = 3\n")
    assert T.code_fingerprint().endswith("+changes")                     # uncommitted change to the loop
    git("commit", "-qam", "three")
    assert T.code_fingerprint() not in (first, first + "+changes")
    assert T.code_fingerprint("HEAD~1", with_changes=False) == first


def test_a_run_resumes_across_commits_of_the_same_code(monkeypatch, tmp_path, capsys):
    out = tmp_path / "tasks.json"
    T.RecordWriter(out.with_suffix(".jsonl")).append(rec(commit="old0000", code="c0de"))
    monkeypatch.setattr(T, "snapshot", lambda rev="HEAD": (tmp_path, "new1111"))
    monkeypatch.setattr(T, "code_fingerprint", lambda *a, **k: "c0de")
    calls = []
    monkeypatch.setattr(T, "run_one", fake_runner({}, calls))
    assert T.main(["--quick", "--out", str(out), "--no-plot"]) == 0 and len(calls) == 9
    assert json.loads(out.read_text())["commit"] == ["new1111", "old0000"]
    monkeypatch.setattr(T, "code_fingerprint", lambda *a, **k: "0ther")
    assert T.main(["--quick", "--seeds", "1", "--out", str(out), "--no-plot"]) == 2
    assert "code: 'c0de' in the file vs '0ther' now" in capsys.readouterr().err


def test_episodes_run_from_a_clean_snapshot_of_the_commit(monkeypatch, tmp_path):
    import subprocess
    import sys
    import tempfile

    monkeypatch.setattr(tempfile, "gettempdir", lambda: str(tmp_path))
    snap, sha = T.snapshot("HEAD")
    assert (snap / "services/reasoner/episode.py").is_file() and len(sha) == 7
    assert T.snapshot("HEAD") == (snap, sha)                      # made once per commit
    (snap / "services/reasoner/episode.py").write_text(
        "import resem3d, sys\nprint('from', resem3d.__file__, sys.argv[1:])\n")
    cmd = T.episode_command("full", "static", "mug_to_plate", 3, 10.0, "realtime", "panda", snap)
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60, cwd=snap, env=T.episode_env())
    assert out.returncode == 0, out.stderr
    assert f"from {snap}/resem3d/__init__.py" in out.stdout and "'mug_to_plate', '--seed', '3'" in out.stdout
    assert cmd[0] == sys.executable


def test_a_missed_grasp_on_points_the_object_left_is_tracking():
    moved = box("handle", (0.5, 0.2, 0.05), (0.016, 0.008, 0.028))
    frozen = {"constraints": [{"id": "mug/handle", "object": "mug", "part": "handle", "region": "handle",
                               "kind": "region", "position": [0.5, 0.0, 0.06], "regions": [moved]}]}
    budget = "retry budget exhausted: ...; last failure: subtask 3: OTHER: after close the postcondition is false"
    r = rec(success=False, state="FAILED", failure="RETRY_BUDGET", message=budget, groundings=[grounded()],
            final=frozen, variant="open-loop", setting="disturbance")
    cause, why = T.classify(r)
    assert cause == "tracking" and "last failure OTHER" in why and "mug/handle" in why
    r["final"]["constraints"][0]["position"] = [0.5, 0.2, 0.06]     # the points were on the object: physics
    assert T.classify(r)[0] == "other"


def test_the_episode_passes_the_controller_its_exact_settings():
    """The episode's controller process is rebuilt from --set pairs alone: they must give the same settings."""
    from resem3d import config as cfg
    from resem3d.controller.service import ControllerConfig
    from resem3d.reasoner.episode import settings_overrides

    built = cfg.build(ControllerConfig, "controller", {"scene_weight": "30", "trigger": "state", "dt": "0.02",
                                                       "scene_cameras": "front,side", "robot": "ur5e",
                                                       "floor_z": "0.01", "base_orientation": "1,0,0,0"})
    pairs = settings_overrides(built)
    assert "scene_weight=30.0" in pairs and "scene_cameras=front,side" in pairs and len(pairs) == 7
    again = cfg.load(ControllerConfig, "controller", toml={}, env={}, overrides=cfg.parse_overrides(pairs))
    assert again == built
    assert settings_overrides(ControllerConfig()) == []


def test_brakes_nobody_asked_for_are_counted_over_episodes():
    from resem3d.bench.tasks import aggregate

    assert aggregate([rec("mug_to_plate", 0)])["episodes_with_lease_lapses"] is None   # older records
    quiet = {"commands_lapsed": 0, "commands_expired": 0, "lease_rechecks_renewed": 3, "controller_lost": 0,
             "brakes": 0}
    rs = [rec("mug_to_plate", 0, brakes=quiet), rec("mug_to_plate", 1, brakes=quiet | {"commands_lapsed": 2}),
          rec("mug_to_plate", 2, brakes=quiet | {"commands_expired": 1})]
    res = aggregate(rs)
    assert res["episodes_with_lease_lapses"] == 1 and res["lease_lapses_total"] == 2
    assert res["deadline_expiries_total"] == 1
    run = next(r for r in res["runs"] if r["seed"] == 1)
    assert run["brakes"]["commands_lapsed"] == 2 and run["brakes"]["lease_rechecks_renewed"] == 3


def test_controller_step_and_rate_are_medians_over_episodes():
    rs = [rec("mug_to_plate", 0, controller={"process": True, "running_steps": 100, "step_ms_p50": 8.0,
                                              "step_ms_p90": 12.0, "rate_hz_p50": 15.0}),
          rec("mug_to_plate", 1, controller={"process": True, "running_steps": 80, "step_ms_p50": 20.0,
                                              "step_ms_p90": 30.0, "rate_hz_p50": 13.0}),
          rec("stir_beaker", 0, controller={"process": True, "running_steps": 0}),   # it never ran a goal
          rec("stir_beaker", 1)]                                                      # an older record
    res = T.build_result(rs)
    assert res["controller_step_ms_p50"] == 14.0 and res["controller_step_ms_p90"] == 21.0
    assert res["controller_rate_hz_p50"] == 14.0
    assert T.build_result([rec("stir_beaker", 1)])["controller_step_ms_p50"] is None


def test_the_episodes_controller_process_dies_with_the_episode(tmp_path):
    """An episode killed with SIGKILL (the benchmark's limit) takes its controller child with it."""
    import os
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "parent.py"
    script.write_text(
        "import sys, time\n"
        "from resem3d.runtime import spawn_dying_with_parent\n"
        "child = spawn_dying_with_parent([sys.executable, '-c', 'import time; time.sleep(60)'])\n"
        "print(child.pid, flush=True)\n"
        "time.sleep(60)\n")
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        child = int(parent.stdout.readline())
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(5)
        deadline = time.monotonic() + 5.0
        alive = True
        while alive and time.monotonic() < deadline:
            try:
                os.kill(child, 0)
                with open(f"/proc/{child}/stat") as f:     # a zombie (reaped by init soon) counts as gone
                    alive = f.read().split()[2] != "Z"
            except (ProcessLookupError, FileNotFoundError):
                alive = False
            time.sleep(0.05)
        assert not alive
    finally:
        parent.kill()
