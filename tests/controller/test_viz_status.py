"""The controller's state-change lines are coalesced, so a flapping state cannot flood the task log."""

from __future__ import annotations

from resem3d.controller.viz import ControllerViz


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def make(clock):
    v = ControllerViz(object(), ["j1"], status_min_s=1.0, clock=clock)
    lines = []
    v.event = lambda text, level="INFO", sim_time=None, wall_ns=0: lines.append((text, level))
    return v, lines


def test_flapping_states_are_coalesced_and_the_log_ends_on_the_current_state():
    clock = Clock()
    v, lines = make(clock)
    v.status("running", "", "reach", 0.0)                      # the first change: at once
    for i in range(20):                                          # 20 flips within 0.5 s: held back
        clock.t = 0.025 * (i + 1)
        v.status("stale" if i % 2 == 0 else "running", "no joint state", "reach", clock.t)
    assert lines == [("running (reach)", "INFO")]
    clock.t = 1.2                                                # the interval passed: the next step flushes
    v._flush_status()
    assert len(lines) == 2
    text, level = lines[1]
    assert text.startswith("running (reach)") and "19 state changes within 1 s not shown" in text
    assert level == "INFO"
    clock.t = 3.0                                                # a lone change later: shown at once, no count
    v.status("fault", "NaN state", "reach", 3.0)
    assert lines[2] == ("fault (reach): NaN state", "ERROR")


def test_a_repeated_state_is_not_a_change():
    clock = Clock()
    v, lines = make(clock)
    for t in (0.0, 2.0, 4.0):
        clock.t = t
        v.status("running", "", "reach", t)
    assert lines == [("running (reach)", "INFO")]
