"""What an EmergencyStop message asks for, decided the same way by every receiver.

Engaging must never depend on anything but a clear request, and releasing must
take an explicit, well-formed one: an empty payload decodes as a message with
every field at its default (``engaged = false``), which used to release the stop,
and bit-flipped payloads decoded as ``engaged = true``. A message is well-formed
when it carries no field this version does not know (a flipped tag or wire type
shows up as one) and asks for exactly one thing: ``engaged = true`` (halt) or
``release = true`` (resume); a release must also have a header stamped with a
wall time. Halting takes no more than that on purpose: a stop that is refused
for a missing stamp would be worse than a spurious one. Anything else is
refused with a reason and changes nothing. (Who may send it is for the bus's
access control to decide; this module only checks what was sent.)
"""

from __future__ import annotations

from google.protobuf import unknown_fields

ENGAGE = "engage"
RELEASE = "release"


def classify(msg) -> tuple[str, str]:
    """(ENGAGE | RELEASE, "") for a well-formed EmergencyStop, else ("", why it is refused)."""
    if len(unknown_fields.UnknownFieldSet(msg)) or len(unknown_fields.UnknownFieldSet(msg.header)):
        return "", "unknown fields (a corrupt or foreign message)"
    if msg.engaged and not msg.release:
        return ENGAGE, ""
    if msg.release and not msg.engaged:
        if not msg.HasField("header") or msg.header.wall_time_ns <= 0:
            return "", "a release without a header stamped with a wall time"
        return RELEASE, ""
    if msg.engaged and msg.release:
        return "", "both engaged and release are set"
    return "", "neither engaged nor release is set"


def engage(reason: str = "", sim_time: float = 0.0):
    """A well-formed request to halt."""
    import time

    from resem3d.proto import common_pb2, control_pb2

    return control_pb2.EmergencyStop(header=common_pb2.Header(sim_time=sim_time, wall_time_ns=time.time_ns()),
                                     engaged=True, reason=reason)


def release(reason: str = "", sim_time: float = 0.0):
    """A well-formed request to resume."""
    import time

    from resem3d.proto import common_pb2, control_pb2

    return control_pb2.EmergencyStop(header=common_pb2.Header(sim_time=sim_time, wall_time_ns=time.time_ns()),
                                     release=True, reason=reason)
