"""`resem3d.demo.request_task`: a task request asked again while the reasoner is busy or silent."""

from __future__ import annotations

import pytest

from resem3d.demo import request_task
from resem3d.proto import keys, tasks_pb2


class ScriptedBus:
    """Answers each request with the next item of `replies`; an exception item is raised."""

    def __init__(self, replies):
        self.replies = list(replies)
        self.asked = []

    def request(self, key, message, reply_type, timeout_s):
        self.asked.append((key, message.task_id, reply_type, timeout_s))
        item = self.replies.pop(0)
        if isinstance(item, Exception):
            raise item
        return item


def status(state, message=""):
    return tasks_pb2.TaskStatus(task_id="t", state=state, message=message)


BUSY = status(tasks_pb2.FAILED, "busy: task 'old' is still running")


def test_busy_and_silent_replies_are_asked_again_until_the_reasoner_takes_the_task():
    bus = ScriptedBus([TimeoutError("no reply"), BUSY, BUSY, status(tasks_pb2.RUNNING)])
    reply = request_task(bus, tasks_pb2.TaskRequest(task_id="t", env="mug_to_plate"), pause_s=0.0)
    assert reply.state == tasks_pb2.RUNNING
    assert len(bus.asked) == 4
    assert {a[0] for a in bus.asked} == {keys.REASONER_TASK}


def test_a_refusal_that_is_not_busy_comes_back_at_once():
    bus = ScriptedBus([status(tasks_pb2.FAILED, "unknown env 'mug'")])
    reply = request_task(bus, tasks_pb2.TaskRequest(task_id="t", env="mug"), pause_s=0.0)
    assert reply.state == tasks_pb2.FAILED and "unknown env" in reply.message
    assert len(bus.asked) == 1


@pytest.mark.parametrize("last, expected", [(BUSY, BUSY), (TimeoutError("no reply"), None)])
def test_when_the_wait_has_run_out_the_last_reply_comes_back_or_none(last, expected):
    bus = ScriptedBus([last])
    assert request_task(bus, tasks_pb2.TaskRequest(task_id="t"), wait_s=0.0, pause_s=0.0) == expected
    assert len(bus.asked) == 1
