"""`Bus`: one Zenoh session with schema-checked publishers, counted and fault-tolerant subscribers, latest-value readers and a heartbeat."""
from __future__ import annotations

import logging
import os
import threading
import time
import uuid
from collections.abc import Callable
from typing import Any

import zenoh

from .. import profiling
from . import keys, security, zenoh_refusals
from .codec import CodecError, encode
from .config import BusConfig, open_session
from .counters import Counters, RateLimitedLog, merge_counts
from .schemas import SchemaError, get_schema, make, validate
from .typed_decode import decode_validated

log = logging.getLogger(__name__)

# Loss is unacceptable for settings and the trial log (a missed "stop" corrupts a study), and they are rare,
# so their publishers BLOCK. Streams where only the newest value matters DROP under congestion instead of
# stalling the producer: a late command is worse than a missing one.
DEFAULT_BLOCK_TOPICS: frozenset[str] = frozenset({keys.APP_CONFIG, keys.TRIAL_EVENT})
ZENOH_LINKS = "zenoh_links"  # the counters' entry for links Zenoh refused (a handshake), beside the topics

Callback = Callable[[dict[str, Any]], None]
TopicCallback = Callable[[str, dict[str, Any]], None]
# Returns None to accept a valid message, or a rejection reason (LatestValue's freshness check).
Gate = Callable[[str, dict[str, Any]], "str | None"]


class Publisher:
    """Publishes schema-valid dict messages on one topic.

    A message that cannot be sent (invalid, over the codec's size limit, a closed session) is counted per reason
    and logged, never raised: a node must not die from what it publishes (e.g. a field copied from its input).
    `publish`/`put` return None then; `counts()` says how many went out and how many failed, and why.
    """

    def __init__(self, bus: Bus, topic: str, reliable_block: bool) -> None:
        schema_name = keys.schema_for(topic)
        if schema_name is None or keys.is_pattern(topic):
            raise ValueError(f"topic {topic!r} has no schema; cannot publish on it")
        self.topic = topic
        self.key = keys.key(topic, bus.rig)
        self.schema = get_schema(schema_name)
        self.reliable_block = reliable_block
        self._has_seq = self.schema.field("seq") is not None
        # A secured bus refuses, here and visibly, what the rig's ACL would make Zenoh drop silently at every peer.
        self._role = bus.cfg.role
        self._acl_denied = not security.may_put(self._role, topic)
        self._session = bus.session_id if self.schema.field("session") is not None else None
        self._seq = 0
        self._closed = False
        self._ratelog = bus._ratelog
        self._count_lock = threading.Lock()
        self.published = 0
        self.failed: dict[str, int] = {}
        self._matched = threading.Event()
        self._pub = bus.session.declare_publisher(
            self.key,
            congestion_control=zenoh.CongestionControl.BLOCK if reliable_block else zenoh.CongestionControl.DROP,
            reliability=zenoh.Reliability.RELIABLE,
        )
        self._listener = self._pub.declare_matching_listener(self._on_matching)
        if self._pub.matching_status.matching:
            self._matched.set()

    def _on_matching(self, status: zenoh.MatchingStatus) -> None:
        if status.matching:
            self._matched.set()
        else:
            self._matched.clear()

    @property
    def matched(self) -> bool:
        """True while at least one subscriber matches this topic."""
        return bool(self._pub.matching_status.matching)

    def wait_matched(self, timeout_s: float = 5.0) -> bool:
        """Wait until a subscriber matches; call before a burst, or its head is sent to nobody."""
        return self._matched.wait(timeout_s) or self.matched

    def _fail(self, reason: str, exc: Exception) -> None:
        with self._count_lock:
            self.failed[reason] = self.failed.get(reason, 0) + 1
        self._ratelog.log(f"publish:{self.topic}:{reason}", "bus: cannot publish on %s: %s (%s)", self.topic,
                          reason, str(exc)[:200])

    def _send(self, build: Callable[[], dict[str, Any]]) -> dict[str, Any] | None:
        if self._acl_denied:
            self._fail("acl.role", PermissionError(f"role {self._role!r} may not put {self.topic} on this rig "
                                                   f"(owners: {security.PUT_OWNERS[self.topic]})"))
            return None
        try:
            msg = build()
            self._pub.put(encode(msg, checked=True))  # make/validate built it: plain values and arrays
        except SchemaError as e:
            self._fail(f"schema.{e.code}", e)
            return None
        except CodecError as e:
            self._fail(f"codec.{e.code}", e)
            return None
        except zenoh.ZError as e:
            self._fail("zenoh", e)
            return None
        with self._count_lock:
            self.published += 1
        return msg

    def put(self, msg: dict[str, Any]) -> dict[str, Any] | None:
        """Validate and send a complete message (as built by schemas.make); the sent message, or None (counted)."""
        if self._session is not None and "session" not in msg:
            msg = {**msg, "session": self._session}
        return self._send(lambda: validate(self.schema.name, msg))

    def publish(self, **fields: Any) -> dict[str, Any] | None:
        """Build, validate and send a message; fills t_s (time.time()), seq (this publisher's counter) and, where
        the schema has one, session (this Bus's id) if absent.

        Returns the message sent, or None when it could not be sent (counted in `counts()` and logged)."""
        fields.setdefault("t_s", time.time())
        if self._session is not None:
            fields.setdefault("session", self._session)
        if self._has_seq and "seq" not in fields:
            fields["seq"] = self._seq
            self._seq += 1
        return self._send(lambda: make(self.schema.name, **fields))

    def counts(self) -> dict[str, object]:
        """{"published": n, "publish_failed": {reason: n}, "publish_failed_total": n}."""
        with self._count_lock:
            return {"published": self.published, "publish_failed": dict(self.failed),
                    "publish_failed_total": sum(self.failed.values())}

    def put_raw(self, payload: bytes) -> None:
        """Send bytes unchecked (not even by the ACL: the peers' Zenoh still refuses them): for tests and tools that
        must produce malformed or forbidden traffic."""
        self._pub.put(payload)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for h in (self._listener, self._pub):
            try:
                h.undeclare()
            except zenoh.ZError:  # session already closed
                pass


class Subscription:
    """Decodes and validates every sample of one topic or pattern; delivers only valid messages and counts the rest per topic."""

    def __init__(self, bus: Bus, topic: str, deliver: TopicCallback, gate: Gate | None = None) -> None:
        self.topic = topic
        self._rig = bus.rig
        self._deliver = deliver
        self._gate = gate
        self._fixed_schema = None if keys.is_pattern(topic) else keys.schema_for(topic)
        if not keys.is_pattern(topic) and self._fixed_schema is None:
            raise ValueError(f"topic {topic!r} has no schema; cannot subscribe to it")
        self._counters: dict[str, Counters] = {}
        self._lock = threading.Lock()
        self._ratelog = bus._ratelog
        # profiling.wrap: the sample handler itself unless a profiled bench asked for it (DEXGEN_PROFILE_DIR).
        self._sub = bus.session.declare_subscriber(keys.key(topic, bus.rig), profiling.wrap(self._on_sample))

    def _counter(self, topic: str) -> Counters:
        c = self._counters.get(topic)
        if c is None:
            with self._lock:
                c = self._counters.setdefault(topic, Counters())
        return c

    def _reject(self, c: Counters, topic: str, reason: str, detail: str) -> None:
        c.count_rejected(reason)
        self._ratelog.log(f"reject:{topic}:{reason}", "bus: rejected message on %s: %s (%s)", topic, reason, detail)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        # Everything here is guarded: an exception escaping into zenoh's thread would lose the sample silently.
        try:
            # A fixed topic is its own key: only a pattern's samples need their key expression read and parsed.
            topic = self.topic if self._fixed_schema is not None else (
                keys.topic_of(str(sample.key_expr), self._rig) or str(sample.key_expr))
            c = self._counter(topic)
            c.count_received()
            if sample.kind != zenoh.SampleKind.PUT:
                self._reject(c, topic, "not_put", str(sample.kind))
                return
            schema_name = self._fixed_schema or keys.schema_for(topic)
            if schema_name is None:
                self._reject(c, topic, "no_schema", "topic carries no schema")
                return
            try:
                msg = decode_validated(schema_name, sample.payload.to_bytes())
            except CodecError as e:
                self._reject(c, topic, f"codec.{e.code}", e.reason)
                return
            except SchemaError as e:
                self._reject(c, topic, f"schema.{e.code}", e.reason)
                return
            if self._gate is not None:
                reason = self._gate(topic, msg)
                if reason is not None:
                    self._reject(c, topic, reason, f"seq={msg.get('seq')} t_s={msg.get('t_s')}")
                    return
            c.count_accepted()
        except Exception:  # noqa: BLE001 - a bug in our own checks must not kill the subscriber
            log.exception("bus: internal error handling a sample on %s", self.topic)
            return
        try:
            self._deliver(topic, msg)
        except Exception as e:  # noqa: BLE001 - the callback's faults are counted, never fatal
            c.count_callback_error()
            self._ratelog.log(f"callback:{topic}", "bus: callback for %s raised %s: %s", topic, type(e).__name__, e)

    def counters(self) -> dict[str, dict[str, object]]:
        """{topic: Counters.as_dict()} for every concrete topic seen."""
        with self._lock:
            items = list(self._counters.items())
        return {t: c.as_dict() for t, c in items}

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except zenoh.ZError:
            pass


MAX_ORDERING_SESSIONS = 32  # publisher sessions whose ordering a LatestValue remembers (oldest forgotten first)
# A seq this far below the last one of its session, with a t_s that does not go back, is a new epoch of the publisher
# (a restart, or the one message before it came with an absurd seq), not a stale message: one message with seq
# 2**63-1 must not lock out the real publisher until restart_after_s. Reordering on the bus is a few messages; a
# publisher at 100 Hz sends 100 in the 1 s window.
MAX_SEQ_BACK = 1000


def publisher_session(msg: dict[str, Any]) -> str:
    """The publisher session a message belongs to: its `extra.origin` (a console sets a new one per process start),
    "" for a publisher that names none. Ordering (seq, t_s) is judged only within one session."""
    extra = msg.get("extra")
    origin = extra.get("origin") if isinstance(extra, dict) else None
    return origin if isinstance(origin, str) else ""


class LatestValue:
    """Keeps the newest valid message of a topic; rejects a message older, by seq or t_s, than the last one of the
    same publisher session (`publisher_session`): a restarted publisher (new session) is never locked out, and a peer
    with a huge seq or a future t_s holds back only its own later messages."""

    def __init__(self, bus: Bus, topic: str, restart_after_s: float = 1.0, gate: Gate | None = None,
                 on_update: Callable[[], None] | None = None,
                 overrides_order: Callable[[dict[str, Any]], bool] | None = None,
                 on_message: Callable[[dict[str, Any]], None] | None = None) -> None:
        # After restart_after_s of silence from a session a lower seq is taken as a restarted publisher (one that
        # names no session of its own), not a stale message.
        self.topic = topic
        self.restart_after_s = restart_after_s
        self._extra_gate = gate  # a node's own plausibility check, run after the freshness check
        self._on_update = on_update  # called (no arguments, on the Zenoh thread) after each new message is stored
        self._on_message = on_message  # called with each stored message (on the Zenoh thread), none skipped
        self._overrides_order = overrides_order  # a message for which this is True is taken whatever its order
        self._lock = threading.Lock()
        self._msg: dict[str, Any] | None = None
        self._arrival = 0.0
        self._arrival_ns = 0
        self._sessions: dict[str, tuple[dict[str, Any], float]] = {}  # session -> (its newest message, arrival)
        self._sub = Subscription(bus, topic, self._store, gate=self._fresh)

    def _fresh(self, topic: str, msg: dict[str, Any]) -> str | None:
        if self._overrides_order is None or not self._overrides_order(msg):
            with self._lock:
                prev, arrival = self._sessions.get(publisher_session(msg), (None, 0.0))
            if prev is not None and time.monotonic() - arrival <= self.restart_after_s:
                if "seq" in msg and "seq" in prev and msg["seq"] <= prev["seq"]:
                    new_epoch = prev["seq"] - msg["seq"] > MAX_SEQ_BACK and msg["t_s"] >= prev["t_s"]
                    if not new_epoch:
                        return "stale.seq"
                if msg["t_s"] < prev["t_s"]:
                    return "stale.time"
        return None if self._extra_gate is None else self._extra_gate(topic, msg)

    def _store(self, topic: str, msg: dict[str, Any]) -> None:
        if self._on_message is not None:
            self._on_message(msg)  # before the store: a reader who sees this message sees its effect too
        now_ns = time.monotonic_ns()
        with self._lock:
            self._msg, self._arrival, self._arrival_ns = msg, now_ns / 1e9, now_ns
            session = publisher_session(msg)
            self._sessions.pop(session, None)
            self._sessions[session] = (msg, now_ns / 1e9)  # re-inserted: dict order is arrival order
            if len(self._sessions) > MAX_ORDERING_SESSIONS:
                del self._sessions[next(iter(self._sessions))]
        if self._on_update is not None:
            self._on_update()  # e.g. set an Event that wakes the node's loop (a wake-up, not work)

    def get_stamped(self, max_age_s: float | None = None) -> tuple[dict[str, Any] | None, int]:
        """(newest message or None, its arrival as time.monotonic_ns()) — read together, so they belong together."""
        with self._lock:
            msg, arrival, arrival_ns = self._msg, self._arrival, self._arrival_ns
        if msg is None or (max_age_s is not None and time.monotonic() - arrival > max_age_s):
            return None, 0
        return msg, arrival_ns

    def get(self, max_age_s: float | None = None) -> dict[str, Any] | None:
        """The newest message, or None if there is none or it arrived more than max_age_s ago."""
        return self.get_stamped(max_age_s)[0]

    @property
    def age_s(self) -> float | None:
        """Seconds since the newest message arrived (local monotonic clock); None if none yet."""
        with self._lock:
            return None if self._msg is None else time.monotonic() - self._arrival

    def counters(self) -> dict[str, dict[str, object]]:
        return self._sub.counters()

    def close(self) -> None:
        self._sub.close()


class Heartbeat:
    """Publishes `heartbeat` on health/<node> at rate_hz from a daemon thread, with the bus's counters."""

    def __init__(self, bus: Bus, node: str, rate_hz: float = 2.0, status: Callable[[], str] | None = None) -> None:
        if rate_hz <= 0:
            raise ValueError("rate_hz must be > 0")
        self.rate_hz = rate_hz
        self._bus = bus
        self._node = node
        self._status = status or (lambda: "ok")
        self._pub = bus.publisher(keys.health(node), reliable_block=False)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"heartbeat-{node}", daemon=True)
        self._thread.start()

    def beat(self) -> dict[str, Any]:
        return self._pub.publish(
            node=self._node, pid=os.getpid(), status=self._status(), rate_hz=self.rate_hz,
            counters=self._bus.counters(),
        )

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        while not self._stop.is_set():
            try:
                self.beat()
            except Exception:  # noqa: BLE001 - a failed beat is logged; the next one may succeed
                log.exception("bus: heartbeat of %s failed", self._node)
            self._stop.wait(period)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._pub.close()


class Bus:
    """One Zenoh session for one node; create publishers, subscriptions, latest-value readers and a heartbeat from it."""

    def __init__(self, cfg: BusConfig | None = None, node: str = "node", session: zenoh.Session | None = None) -> None:
        self.cfg = cfg or BusConfig()
        self.rig = self.cfg.rig
        self.node = node
        # Names this Bus's publishers in messages whose schema has a `session` field (glove frames): a consumer
        # follows one publisher and counts frames from any other, and a restarted publisher gets a new one.
        self.session_id = uuid.uuid4().hex[:12]
        self._own_session = session is None
        self.session = session if session is not None else open_session(self.cfg)
        self._ratelog = RateLimitedLog(log)
        self._publishers: list[Publisher] = []
        self._subs: list[Subscription | LatestValue] = []
        self._heartbeat: Heartbeat | None = None
        self._closed = False
        self._link_listener = None
        if self.cfg.auth is not None:
            log.info("bus: %s joins rig %r as role %r (Zenoh usrpwd%s, ACL%s)", node, self.rig, self.cfg.role,
                     " + TLS" if self.cfg.auth.tls else "", "" if self.cfg.auth.dictionary_file else "; listens nowhere")
            if self._own_session:  # who is on the other end of each link, in the log (TLS: its certificate's role)
                self._link_listener = self.session.info.declare_link_events_listener(self._on_link, history=True)

    def _on_link(self, event: zenoh.LinkEvent) -> None:
        try:
            link = event.link
            up = event.kind == zenoh.SampleKind.PUT
            log.info("bus: %s link %s %s <-> %s, peer %s, role %s", self.node, "up" if up else "down", link.src,
                     link.dst, str(link.zid)[:8], link.auth_identifier or "not named (a link without TLS)")
        except Exception:  # noqa: BLE001 - a log line must never hurt the session
            log.debug("bus: link event not logged", exc_info=True)

    def peer_roles(self) -> dict[str, str | None]:
        """Each linked peer's zid -> its role as the link authenticated it (TLS certificate name), None if unnamed."""
        return {str(link.zid): link.auth_identifier for link in self.session.info.links()}

    def publisher(self, topic: str, reliable_block: bool | None = None) -> Publisher:
        """Publisher for topic; reliable_block=None takes DEFAULT_BLOCK_TOPICS (BLOCK for app/config, trial/event)."""
        if reliable_block is None:
            reliable_block = topic in DEFAULT_BLOCK_TOPICS
        p = Publisher(self, topic, reliable_block)
        self._publishers.append(p)
        return p

    def subscribe(self, topic: str, callback: Callback) -> Subscription:
        """Call callback(msg) with every valid message on topic (runs on a Zenoh thread: keep it short)."""
        s = Subscription(self, topic, lambda _t, m: callback(m))
        self._subs.append(s)
        return s

    def subscribe_all(self, callback: TopicCallback, pattern: str = keys.ALL) -> Subscription:
        """Call callback(topic, msg) with every valid message on every topic matching pattern (the recorder)."""
        s = Subscription(self, pattern, callback)
        self._subs.append(s)
        return s

    def latest(self, topic: str, restart_after_s: float = 1.0, gate: Gate | None = None,
               on_update: Callable[[], None] | None = None,
               overrides_order: Callable[[dict[str, Any]], bool] | None = None,
               on_message: Callable[[dict[str, Any]], None] | None = None) -> LatestValue:
        """A LatestValue reader on topic; `gate(topic, msg)` may reject a message by returning a reason (counted);
        `on_update()` is called after each accepted message is stored (wake a loop with it; keep it tiny);
        `on_message(msg)` with each accepted message; `overrides_order(msg)` True accepts a message out of order
        (an e-stop)."""
        lv = LatestValue(self, topic, restart_after_s, gate, on_update, overrides_order, on_message)
        self._subs.append(lv)
        return lv

    def last_received(self, topic: str, max_age_s: float | None = None) -> dict[str, Any] | None:
        """The newest message this bus's `latest` readers of topic hold (what the node's next tick acts on; a test
        waits on it to know a message got in), None when there is none, or it is older than max_age_s."""
        held = [s.get_stamped(max_age_s) for s in self._subs if isinstance(s, LatestValue) and s.topic == topic]
        held = [h for h in held if h[0] is not None]
        return max(held, key=lambda h: h[1])[0] if held else None

    def start_heartbeat(self, rate_hz: float = 2.0, status: Callable[[], str] | None = None) -> Heartbeat:
        """Start publishing this node's heartbeat (once per Bus)."""
        if self._heartbeat is None:
            self._heartbeat = Heartbeat(self, self.node, rate_hz, status)
        return self._heartbeat

    def counters(self) -> dict[str, dict[str, object]]:
        """{topic: counts} summed over this node's subscriptions (two subscriptions on a topic count a sample twice),
        plus `published` / `publish_failed` for the topics it publishes."""
        per_topic: dict[str, list[dict[str, object]]] = {}
        for s in self._subs:
            for t, d in s.counters().items():
                per_topic.setdefault(t, []).append(d)
        out: dict[str, dict[str, object]] = {t: merge_counts(ds) for t, ds in per_topic.items()}
        for p in self._publishers:  # what this node sent, and what it could not send
            mine = out.setdefault(p.topic, {})
            for k, v in p.counts().items():
                if isinstance(v, dict):
                    merged: dict[str, int] = dict(mine.get(k) or {})  # type: ignore[call-overload]
                    for r, n in v.items():
                        merged[r] = merged.get(r, 0) + n
                    mine[k] = merged
                else:
                    mine[k] = int(mine.get(k, 0)) + int(v)  # type: ignore[call-overload]
        # What this process's Zenoh refused, where it watches (`dexgen node` on a secured rig): messages per topic
        # and sending role, links per reason.
        acl, links = zenoh_refusals.counters_for(self.rig)
        for topic, by_role in acl.items():
            mine = out.setdefault(topic, {})
            mine["zenoh_refused"] = by_role
            mine["zenoh_refused_total"] = sum(by_role.values())
        if links:
            out[ZENOH_LINKS] = {"refused": links, "refused_total": sum(links.values())}
        return out

    def close(self) -> None:
        """Stop the heartbeat, undeclare everything and close the session (if this Bus opened it); idempotent."""
        if self._closed:
            return
        self._closed = True
        if self._heartbeat is not None:
            self._heartbeat.stop()
            self._heartbeat = None
        for s in self._subs:
            s.close()
        for p in self._publishers:
            p.close()
        self._subs.clear()
        self._publishers.clear()
        if self._link_listener is not None:
            try:
                self._link_listener.undeclare()
            except zenoh.ZError:
                pass
        if self._own_session:
            self.session.close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
