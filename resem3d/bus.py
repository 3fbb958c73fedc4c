"""The Zenoh bus: one session from configuration, typed publish/subscribe and
request/reply over the messages of `resem3d.proto`.

Payloads are serialised protobuf messages; each carries the Zenoh encoding
``application/protobuf;<full message name>`` so that a subscriber can tell a
message of the wrong type from a corrupt one. A payload that does not decode is
logged (at most once a second per key) and counted, and never reaches the
callback or stops the subscriber.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import threading
import time
from collections import Counter
from pathlib import Path
from dataclasses import dataclass, field
from typing import Callable, Generic, Literal, TypeVar

import zenoh
from google.protobuf.message import DecodeError, Message

from resem3d import config as cfg
from resem3d import wire

log = logging.getLogger("resem3d.bus")
M = TypeVar("M", bound=Message)
R = TypeVar("R", bound=Message)

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"


@dataclass(kw_only=True)
class BusConfig:
    """How a service joins the Zenoh network.

    Default: peer mode on loopback; the peer listens on a free loopback port and
    connects to the local router that `resem3d up` starts (gossip then lets the
    peers connect to each other directly, with shared memory). Multicast
    scouting is off so that nothing leaves the machine unless configured.

    A peer needs a listener for others to reach it: the router does not
    forward between peers (it expects them to connect to each other), so a
    peer with ``listen=[]`` only talks to the endpoints it connects to itself.
    """

    mode: Literal["peer", "client", "router"] = "peer"
    connect: list[str] = field(default_factory=lambda: [DEFAULT_ROUTER])
    listen: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:0"])
    multicast_scouting: bool = False
    shared_memory: bool = True
    # Authentication (Zenoh usrpwd): this session's user name, and a file whose first line is its password.
    user: str = ""
    password_file: str = ""
    # A router only: the users it accepts ("user:password" lines; set: every session must authenticate),
    # and whether it enforces ACCESS_RULES (who may publish what). Peers reach each other directly,
    # past the router: with access control on, the services must be clients (mode = "client").
    users_file: str = ""
    access_control: bool = False

    def __post_init__(self) -> None:
        for endpoint in [*self.connect, *self.listen]:
            proto, sep, address = endpoint.partition("/")
            cfg.check(bool(sep) and proto in ("tcp", "udp", "tls", "quic", "unixsock-stream", "ws")
                      and bool(address), "bus", "connect/listen", endpoint,
                      "an endpoint such as tcp/127.0.0.1:7447")
        cfg.check(self.mode != "client" or bool(self.connect), "bus", "connect", self.connect,
                  "at least one router endpoint in client mode")
        cfg.check(bool(self.user) == bool(self.password_file), "bus", "user/password_file",
                  (self.user, self.password_file), "both or neither")
        for name in ("password_file", "users_file"):
            path = getattr(self, name)
            cfg.check(not path or Path(path).is_file(), "bus", name, path, "a readable file")
        cfg.check(not self.access_control or (self.mode == "router" and bool(self.users_file)), "bus",
                  "access_control", self.access_control, "only on a router with a users_file")

    def to_zenoh(self) -> zenoh.Config:
        import json

        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        listen = list(self.listen)
        if self.mode == "client":
            listen = []
        conf.insert_json5("listen/endpoints", json.dumps(listen))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        conf.insert_json5("transport/shared_memory/enabled", json.dumps(self.shared_memory))
        auth = {}
        if self.user:
            auth.update(user=self.user, password=_first_line(self.password_file))
        if self.users_file:
            auth["dictionary_file"] = str(Path(self.users_file).resolve())
        if auth:
            conf.insert_json5("transport/auth/usrpwd", json.dumps(auth))
        if self.access_control:
            conf.insert_json5("access_control", json.dumps(access_control(read_users(self.users_file))))
        return conf


# Who may publish on the keys that move the arm or set the time (resem3d.proto.keys); every
# other key is open to every authenticated user.
ACCESS_RULES: dict[str, tuple[str, ...]] = {
    "resem3d/*/cmd/joint_velocity": ("controller",),
    "resem3d/*/joint_state": ("simulator",),
    "resem3d/sim/clock": ("simulator",),
}


def _first_line(path: str) -> str:
    return Path(path).read_text().splitlines()[0].strip() if path else ""


def read_users(path: str) -> list[str]:
    """The user names of a Zenoh usrpwd dictionary file ("user:password" lines)."""
    names = []
    for line in Path(path).read_text().splitlines():
        name, sep, _ = line.strip().partition(":")
        if sep and name:
            names.append(name)
    return names


def access_control(users: list[str], rules: dict[str, tuple[str, ...]] | None = None) -> dict:
    """Zenoh's access_control section for a router: on each key of `rules`, puts coming in from a
    user not named for it are denied; everything else is allowed."""
    rules = ACCESS_RULES if rules is None else rules
    acl: dict = {"enabled": True, "default_permission": "allow", "rules": [], "subjects": [], "policies": []}
    for subject in sorted(set(users)):
        acl["subjects"].append({"id": f"user_{subject}", "usernames": [subject]})
    for k, (key, allowed) in enumerate(sorted(rules.items())):
        acl["rules"].append({"id": f"deny_{k}", "messages": ["put", "delete"], "flows": ["ingress"],
                             "permission": "deny", "key_exprs": [key]})
        denied = [f"user_{u}" for u in sorted(set(users)) if u not in allowed]
        if denied:
            acl["policies"].append({"rules": [f"deny_{k}"], "subjects": denied})
    return acl


def free_loopback_endpoint() -> str:
    """A loopback TCP endpoint on a port that is free now (private stacks, tests, benchmarks)."""
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"


def load_bus_config(**overrides) -> BusConfig:
    return cfg.load(BusConfig, "bus", overrides=overrides)


@functools.lru_cache(maxsize=None)
def encoding_of(msg_type: type[Message]) -> zenoh.Encoding:
    return zenoh.Encoding.APPLICATION_PROTOBUF.with_schema(msg_type.DESCRIPTOR.full_name)


@functools.lru_cache(maxsize=None)
def _encoding_text(msg_type: type[Message]) -> str:
    return str(encoding_of(msg_type))


class BadPayload(ValueError):
    """A payload that is not the expected message."""


def check_encoding(msg_type: type[Message], encoding: str | None) -> None:
    """Raise BadPayload when a payload's Zenoh encoding names another message type."""
    if encoding is not None:
        expected = _encoding_text(msg_type)
        if encoding != expected:
            raise BadPayload(f"encoding is {encoding!r}, expected {expected!r}")


def decode(msg_type: type[M], payload: bytes, encoding: str | None = None) -> M:
    """Parse `payload` as `msg_type`; raise BadPayload saying why it is not."""
    check_encoding(msg_type, encoding)
    msg = msg_type()
    try:
        msg.ParseFromString(payload)
    except (DecodeError, ValueError, RuntimeError) as exc:
        raise BadPayload(f"does not decode as {msg_type.DESCRIPTOR.full_name}: {exc}") from None
    return msg


class _RateLimitedLog:
    def __init__(self, period_s: float = 1.0) -> None:
        self.period_s = period_s
        self.last: dict[str, float] = {}

    def warning(self, key: str, text: str, *args) -> None:
        now = time.monotonic()
        if now - self.last.get(key, -1e9) >= self.period_s:
            self.last[key] = now
            log.warning(text, *args)


class TypedPublisher(Generic[M]):
    def __init__(self, bus: "Bus", key: str, msg_type: type[M], *, drop_when_congested: bool) -> None:
        self.key = key
        self.msg_type = msg_type
        congestion = zenoh.CongestionControl.DROP if drop_when_congested else zenoh.CongestionControl.BLOCK
        self._pub = bus.session.declare_publisher(key, encoding=encoding_of(msg_type),
                                                  congestion_control=congestion)
        self.sent = 0

    def put(self, msg: M, blobs: dict[str, object] | None = None) -> None:
        """Publish `msg`; `blobs` ({"color.data": array, ...}) fill big bytes fields without copies."""
        if not isinstance(msg, self.msg_type):
            raise TypeError(f"{self.key} carries {self.msg_type.__name__}, not {type(msg).__name__}")
        self._pub.put(wire.encode(msg, blobs) if blobs else msg.SerializeToString())
        self.sent += 1

    @property
    def has_subscribers(self) -> bool:
        return bool(self._pub.matching_status.matching)

    def close(self) -> None:
        self._pub.undeclare()


class Bus:
    """A Zenoh session with typed helpers. Use as a context manager or close()."""

    def __init__(self, config: BusConfig | None = None) -> None:
        self.config = config or BusConfig()
        self.session = zenoh.open(self.config.to_zenoh())
        self.counters: Counter[str] = Counter()
        self._declared: list = []
        self._bad_log = _RateLimitedLog()
        self._lock = threading.Lock()
        self._closing = False

    @property
    def closed(self) -> bool:
        """True from the moment close() begins: a worker thread that outlives its service stops on it."""
        return self._closing or self.session.is_closed()

    def __enter__(self) -> "Bus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._closing = True
        for entity in reversed(self._declared):
            try:
                entity.undeclare()
            except Exception:  # already gone with a closed session
                pass
        self._declared.clear()
        if not self.session.is_closed():
            self.session.close()

    def _count(self, name: str) -> None:
        with self._lock:
            self.counters[name] += 1

    # -- publish / subscribe ------------------------------------------------
    def publisher(self, key: str, msg_type: type[M], *, drop_when_congested: bool = False) -> TypedPublisher[M]:
        pub = TypedPublisher(self, key, msg_type, drop_when_congested=drop_when_congested)
        self._declared.append(pub._pub)
        return pub

    def put(self, key: str, msg: Message) -> None:
        """Publish one message on `key` without declaring a publisher (low-rate keys such as a job's)."""
        self.session.put(key, msg.SerializeToString(), encoding=encoding_of(type(msg)))
        self._count("messages_out")

    def subscribe(self, key: str, msg_type: type[M], callback: Callable, *, blobs: tuple[str, ...] = ()):
        """Call `callback(msg)` for each message on `key` (a key expression).

        With `blobs` (bytes-field paths such as "color.data"), those fields are
        not copied into the message: `callback(msg, {path: memoryview})`.
        Runs on Zenoh's thread: keep the callback short or hand work to a queue.
        Bad payloads and exceptions in the callback are logged and counted.
        """
        if blobs:
            for path in blobs:
                wire._field_path(msg_type.DESCRIPTOR, path)  # fail now, not per message

        def on_sample(sample: zenoh.Sample) -> None:
            self._count("messages_in")
            try:
                payload = sample.payload.to_bytes()
                encoding = str(sample.encoding)
                if blobs:
                    check_encoding(msg_type, encoding)
                    try:
                        args = wire.decode(msg_type, payload, blobs)
                    except (DecodeError, ValueError, RuntimeError) as exc:
                        raise BadPayload(f"does not decode as {msg_type.DESCRIPTOR.full_name}: {exc}") from None
                else:
                    args = (decode(msg_type, payload, encoding),)
            except BadPayload as exc:
                self._count("decode_errors")
                self._bad_log.warning(str(sample.key_expr), "dropped a bad payload on %s: %s",
                                      sample.key_expr, exc)
                return
            try:
                callback(*args)
            except Exception:
                self._count("callback_errors")
                log.exception("subscriber callback for %s failed", sample.key_expr)

        sub = self.session.declare_subscriber(key, on_sample)
        self._declared.append(sub)
        return sub

    # -- request / reply ----------------------------------------------------
    def queryable(self, key: str, request_type: type[M], reply_type: type[R],
                  handler: Callable[[M], R], *, on_error: Callable[[str], R] | None = None):
        """Serve `key`: decode each request, call handler, send its reply.

        A request that does not decode, or a handler that raises, is answered
        with `on_error(text)` when given (a reply message carrying the error),
        else with a Zenoh error reply; the queryable keeps serving.
        """

        def fail(query: zenoh.Query, text: str) -> None:
            self._count("request_errors")
            log.warning("request on %s failed: %s", query.key_expr, text)
            if on_error is not None:
                query.reply(query.key_expr, on_error(text).SerializeToString(), encoding=encoding_of(reply_type))
            else:
                query.reply_err(text.encode())

        def on_query(query: zenoh.Query) -> None:
            # `with`: the query is final when the block ends, even if a logged
            # traceback still holds a reference to it (the caller would
            # otherwise wait for its timeout).
            with query:
                answer(query)

        def answer(query: zenoh.Query) -> None:
            self._count("requests_in")
            payload = query.payload.to_bytes() if query.payload is not None else b""
            enc = str(query.encoding) if query.encoding is not None and payload else None
            try:
                request = decode(request_type, payload, enc)
            except BadPayload as exc:
                fail(query, f"bad request: {exc}")
                return
            try:
                reply = handler(request)
            except Exception as exc:
                log.exception("handler for %s failed", query.key_expr)
                fail(query, f"{type(exc).__name__}: {exc}")
                return
            query.reply(query.key_expr, reply.SerializeToString(), encoding=encoding_of(reply_type))

        queryable = self.session.declare_queryable(key, on_query)
        self._declared.append(queryable)
        return queryable

    def request(self, key: str, request: Message, reply_type: type[R], *, timeout_s: float = 10.0) -> R:
        """Send `request` to the queryable on `key` and return its first reply.

        Raises TimeoutError when no queryable answers, RuntimeError on an error reply.
        """
        replies = self.session.get(key, payload=request.SerializeToString(),
                                   encoding=encoding_of(type(request)), timeout=timeout_s)
        for reply in replies:
            if reply.ok is not None:
                return decode(reply_type, reply.ok.payload.to_bytes(), str(reply.ok.encoding))
            raise RuntimeError(f"{key}: {reply.err.payload.to_bytes().decode(errors='replace')}")
        raise TimeoutError(f"no reply on {key} within {timeout_s:.1f} s (is the service running?)")

    # -- liveliness -----------------------------------------------------------
    def announce(self, key: str):
        token = self.session.liveliness().declare_token(key)
        self._declared.append(token)
        return token

    def watch(self, key_expr: str, on_change: Callable[[str, bool], None]):
        """Call `on_change(key, alive)` for every liveliness token matching `key_expr`:
        once for each token alive now (history), then at each appearance (True) and
        disappearance (False). A process that dies (kill -9 included) loses its
        tokens when its transport closes. Runs on Zenoh's thread; exceptions are logged."""
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                on_change(str(sample.key_expr), sample.kind != zenoh.SampleKind.DELETE)
            except Exception:
                self._count("callback_errors")
                log.exception("liveliness callback for %s failed", sample.key_expr)

        sub = self.session.liveliness().declare_subscriber(key_expr, on_sample, history=True)
        self._declared.append(sub)
        return sub

    def alive(self, key_expr: str, timeout_s: float = 0.3) -> list[str]:
        """Key expressions of the live tokens matching `key_expr`.

        A liveliness subscriber with history, listened to for `timeout_s`: in
        this Zenoh version a liveliness get() now and then misses a reply from a
        peer reached through gossip (about 1 in 40 here), the subscriber did not.
        """
        found: set[str] = set()
        lock = threading.Lock()

        def on_sample(sample: zenoh.Sample) -> None:
            with lock:
                if sample.kind == zenoh.SampleKind.DELETE:
                    found.discard(str(sample.key_expr))
                else:
                    found.add(str(sample.key_expr))

        sub = self.session.liveliness().declare_subscriber(key_expr, on_sample, history=True)
        time.sleep(timeout_s)
        sub.undeclare()
        with lock:
            return sorted(found)


def replace(config: BusConfig, **changes) -> BusConfig:
    return dataclasses.replace(config, **changes)
