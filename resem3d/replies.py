"""One shape for the error replies of every service's queryables.

A refused or failed request is answered with the service's reply message,
``ok = false`` (TaskStatus: ``state = FAILED``) and an error text that starts
with its kind: ``"<kind>: <what and why>"``, the kind one of KINDS:

- ``bad_request``: the request itself is wrong (does not decode, a value out of
  range, unknown names); sending it again will not help;
- ``busy``: the service is doing something else now (one task at a time);
- ``failed``: the request was fine but carrying it out failed;
- ``service_lost``: a service it needs disappeared.
"""

from __future__ import annotations

import math

KINDS = ("bad_request", "busy", "failed", "service_lost")


class BadRequest(ValueError):
    """A request that is refused as it is (answered as ``bad_request: <text>``)."""


def error_text(kind: str, text: str) -> str:
    if kind not in KINDS:
        raise ValueError(f"error kind {kind!r} is not one of {KINDS}")
    return f"{kind}: {text}"


def error_kind(text: str) -> str:
    """The kind of an error text ('' when it has none)."""
    kind, sep, _ = text.partition(": ")
    return kind if sep and kind in KINDS else ""


def require(condition: bool, text: str) -> None:
    if not condition:
        raise BadRequest(text)


def finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)
