"""The loop's rates while two HTTP jobs run: `resem3d bench loop_jobs` with short windows.

The simulator, perception (tracking five parts) and the controller (alternating reach goals)
run as processes; the camera, tracker and controller rates are measured over a window
before, then over a window while a reconstruction job and a training job both run (their
services started as processes, the jobs at the services' job_nice in the SCHED_IDLE class). See
resem3d/bench/loop_jobs.py for what each rate counts.

A third window follows with the jobs cancelled and their services stopped. Asserted, for
each of the camera, tracker and controller rates: the rate while the jobs run is at least
0.97 of its target (controller 15 Hz, camera and tracker the configured camera_hz), or, on a
machine too loaded to reach the target even without the jobs, at least half the mean of
the windows before and after (the bracket). Half proves the jobs do not starve the loop (a
starved loop falls to a small fraction); on this shared machine others' load moved the camera
rate from 5.5-6.8 Hz to 4.0 within a minute (load 10, 2026-12-21), so a tighter bound tests the
neighbours. The figures against the targets are `resem3d bench loop_jobs`'s. Both jobs must
have run through the whole window.
"""

from __future__ import annotations

import pytest

pytest.importorskip("sapien")
pytest.importorskip("torch")

from resem3d.bench.loop_jobs import HELD, measure  # noqa: E402

pytestmark = pytest.mark.slow

BRACKET_FRACTION = 0.5


def _misses(out) -> list:
    before, during, after, targets = out["before"], out["during"], out["after"], out["targets"]
    misses = []
    for rate, target in targets.items():
        bracket = (before[rate] + after[rate]) / 2
        floor = min(HELD * target, BRACKET_FRACTION * bracket)
        if during[rate] < floor:
            misses.append((rate, during[rate], round(floor, 2), target, before[rate], after[rate]))
    return misses


@pytest.mark.timeout(1200)
def test_the_loop_keeps_its_rates_while_two_jobs_run(tmp_path):
    """A miss is measured once more: a neighbour's burst passes the second time, a loop that the
    jobs starve misses twice (in one clean-clone suite the camera fell to 3.8 Hz against a floor of
    4.2 while the same test alone gave 6.3 during, 8.2 / 6.1 around it)."""
    for attempt in (1, 2):
        work = tmp_path / f"try{attempt}"
        work.mkdir()
        out = measure(window_s=10.0, switch_s=3.0, objects=20, seed=0, work=work, after_s=10.0)
        before, during, after = out["before"], out["during"], out["after"]
        for name, w in (("before", before), ("during", during), ("after", after)):
            print(f"\n{name} (load {w['load_avg_1m']:.1f}): {w}", end="")
        print(f"\njobs {out['jobs']}")
        assert during["both_running"] and during["window_s"] >= 9.5, out
        misses = _misses(out)
        if not misses:
            break
        print(f"\nattempt {attempt}: below the floor: {misses}")
    assert not misses, misses
    assert during["constraints_hz"] >= during["tracker_hz"]     # a set per tracked frame at least
