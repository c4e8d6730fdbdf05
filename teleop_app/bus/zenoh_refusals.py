"""Zenoh's own refusals, counted and logged: what a secured rig's peers had refused, visible in the node that refused.

zenoh-python 1.x has no counter of what Zenoh refuses. Zenoh writes each decision to its log instead (Rust's
`tracing`, to the process's standard output, fd 1):

* the access control checks every message on ingress against its cache of permissions and writes, at trace level,
  `Using cached result: <zid> is unauthorized to Put (ingress) on <key>` for each one it drops (and `... is
  authorized ...` for each one it lets in); when it builds that cache it writes the subject behind the zid
  (`<zid> on Interface(lo)+CertCommonName(console)+Username(console)+... is ...`), which names the role;
* the usrpwd handshake writes, at debug level, `UsrPwd extension - Recv OpenSyn. Invalid password.` for a wrong
  password and `... Recv InitSyn. Expected extension.` for a peer that brought no credentials at all;
* the TLS listener warns `received corrupt message` when a peer dials it without TLS.

`watch()` (once per process, before the first session opens: `dexgen node` calls it for a secured rig) starts
Zenoh's logger with just those targets and reads fd 1 through a pipe on a thread of its own: each refusal is
counted (per key and role, per handshake reason) and logged at WARNING (rate-limited); every other line goes on to
where standard output went before, unchanged. `Bus.counters()` adds the counts to the node's heartbeat.
A RUST_LOG of the user's own is kept (ours is added to it) and then every Zenoh line is passed on as well.
"""
from __future__ import annotations

import atexit
import fcntl
import logging
import os
import re
import sys
import threading
from dataclasses import dataclass

from . import keys
from .config import start_zenoh_log
from .counters import RateLimitedLog

log = logging.getLogger(__name__)

ACL_TARGET = "zenoh::net::routing::interceptor::access_control"
# Only the targets whose lines we read: the accept side of the handshake (its debug lines are a few per link) and
# the TLS listener's warnings. Each allowed message costs one trace line of the ACL target: measured in docs/bus.md.
DIRECTIVES = (f"{ACL_TARGET}=trace,zenoh_transport::unicast::establishment::accept=debug,"
              "zenoh_link_tls::unicast=warn")
_MARKERS = (b"zenoh::net::routing::interceptor::access_control", b"zenoh_transport::unicast::establishment::accept",
            b"zenoh_link_tls::unicast")
# The ACL's line for every message it lets in (one per message received): passed over on bytes, before any decoding
# or regex, since it is by far the most frequent line and never a refusal.
_LET_IN = (b"Using cached result: ", b" is authorized to ")
_PIPE_BYTES = 1 << 20  # room for seconds of trace lines should the reader thread wait for the GIL

_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_CACHED = re.compile(r"Using cached result: ([0-9a-f]+) is (un)?authorized to (.+?) \((ingress|egress)\) on (\S+)")
_SUBJECT = re.compile(r"\s([0-9a-f]{8,}) on (\S*?)\s+is (?:un)?authorized to ")
_ROLE = re.compile(r"(?:Username|CertCommonName)\(([^)]*)\)")
HANDSHAKE_REASONS = {  # what a line says -> the reason it is counted under
    "Invalid password": "invalid_password",
    "Expected extension": "no_credentials",
    "received corrupt message": "not_tls",
}


@dataclass(frozen=True)
class Refusal:
    """One message Zenoh dropped (`key`, `action` set, `zid` the sender) or one handshake it refused (`reason`)."""

    reason: str  # "acl" for a dropped message, else a HANDSHAKE_REASONS value
    key: str = ""
    action: str = ""
    zid: str = ""


def parse_line(line: str) -> Refusal | tuple[str, str] | None:
    """One line of Zenoh's log: a Refusal, (zid, role) where a line names the role behind a zid, or None."""
    line = _ANSI.sub("", line)
    m = _CACHED.search(line)
    if m:
        if m.group(2) is None:  # authorized: the message went in
            return None
        return Refusal("acl", key=m.group(5), action=m.group(3), zid=m.group(1))
    m = _SUBJECT.search(line)
    if m:
        roles = _ROLE.findall(m.group(2))
        return (m.group(1), roles[0]) if roles else None
    for text, reason in HANDSHAKE_REASONS.items():
        if text in line:
            return Refusal(reason)
    return None


class RefusalCounts:
    """Refusals counted from Zenoh's log lines, thread-safe; `feed` takes lines, the readers take copies."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._roles: dict[str, str] = {}  # zid -> the role its subject named
        self._acl: dict[tuple[str, str], int] = {}  # (key, role) -> messages dropped
        self._handshake: dict[str, int] = {}  # reason -> links refused
        self._ratelog = RateLimitedLog(log)

    def feed(self, line: str) -> None:
        got = parse_line(line)
        if got is None:
            return
        if isinstance(got, tuple):
            with self._lock:
                self._roles[got[0]] = got[1]
            return
        if got.reason == "acl":
            with self._lock:
                role = self._roles.get(got.zid, f"zid {got.zid[:8]}")
                self._acl[(got.key, role)] = self._acl.get((got.key, role), 0) + 1
            self._ratelog.log(f"acl:{got.key}:{role}", "bus: Zenoh refused a %s on %s from role %s (peer %s): "
                              "that role may not send it on this rig", got.action, got.key, role, got.zid[:8])
        else:
            with self._lock:
                self._handshake[got.reason] = self._handshake.get(got.reason, 0) + 1
            self._ratelog.log(f"link:{got.reason}", "bus: Zenoh refused a peer's link: %s", got.reason)

    def acl(self) -> dict[tuple[str, str], int]:
        with self._lock:
            return dict(self._acl)

    def handshake(self) -> dict[str, int]:
        with self._lock:
            return dict(self._handshake)


class _Tap:
    """fd 1 through a pipe: Zenoh's lines of our targets are counted, the rest is written on to the old fd 1."""

    def __init__(self, counts: RefusalCounts, pass_zenoh_lines: bool) -> None:
        self.counts = counts
        self._pass_zenoh = pass_zenoh_lines
        sys.stdout.flush()
        self._out = os.dup(1)
        r, w = os.pipe()
        try:
            fcntl.fcntl(w, 1031, _PIPE_BYTES)  # F_SETPIPE_SZ (Linux); the default 64 KiB also works
        except OSError:
            pass
        os.dup2(w, 1)
        os.close(w)
        self._r = r
        self._thread = threading.Thread(target=self._read, name="zenoh-refusals", daemon=True)
        self._thread.start()
        atexit.register(self.stop)

    def _read(self) -> None:
        rest = b""
        while True:
            try:
                chunk = os.read(self._r, 1 << 16)
            except OSError:
                return
            if not chunk:
                if rest:
                    os.write(self._out, rest)
                return
            lines = (rest + chunk).split(b"\n")
            rest = lines.pop()
            passed = []
            for raw in lines:
                if _LET_IN[0] in raw and _LET_IN[1] in raw:
                    if self._pass_zenoh:
                        passed.append(raw)
                    continue
                if any(mk in raw for mk in _MARKERS):
                    try:
                        self.counts.feed(raw.decode("utf-8", "replace"))
                    except Exception:  # noqa: BLE001 - a line we cannot read must not stop the node's output
                        log.debug("bus: Zenoh log line not read", exc_info=True)
                    if not self._pass_zenoh:
                        continue
                passed.append(raw)
            if passed:
                try:
                    os.write(self._out, b"\n".join(passed) + b"\n")
                except OSError:
                    pass

    def stop(self) -> None:
        """Give fd 1 back (what is still in the pipe is written on) — at exit, so nothing printed last is lost."""
        try:
            sys.stdout.flush()
        except (OSError, ValueError):
            pass
        os.dup2(self._out, 1)  # the pipe's last write end closes: the reader drains it and ends
        self._thread.join(timeout=2.0)


_lock = threading.Lock()
_tap: _Tap | None = None


def watch() -> RefusalCounts:
    """Start counting Zenoh's refusals in this process (idempotent); call before the first Zenoh session opens."""
    global _tap
    with _lock:
        if _tap is None:
            user = os.environ.get("RUST_LOG")
            os.environ["RUST_LOG"] = f"{user},{DIRECTIVES}" if user else DIRECTIVES
            _tap = _Tap(RefusalCounts(), pass_zenoh_lines=bool(user))
            start_zenoh_log()
        return _tap.counts


def watching() -> RefusalCounts | None:
    """The counts of `watch()`, or None when this process does not watch."""
    return None if _tap is None else _tap.counts


def counters_for(rig: str) -> tuple[dict[str, dict[str, int]], dict[str, int]]:
    """({topic: {role: messages dropped}} for the rig's keys, {reason: links refused}); empty when not watching.
    Keys of other rigs (a stranger's guess) count under their full key."""
    counts = watching()
    if counts is None:
        return {}, {}
    per_topic: dict[str, dict[str, int]] = {}
    for (key, role), n in counts.acl().items():
        by_role = per_topic.setdefault(keys.topic_of(key, rig) or key, {})
        by_role[role] = by_role.get(role, 0) + n
    return per_topic, counts.handshake()
