"""Zenoh's refusals read from its own log (`teleop_app.bus.zenoh_refusals`): the line parser on lines as Zenoh
1.x writes them, the console's summary of a heartbeat's counts, and the fd-1 tap passing other output through.
The refusals of a real secured rig, counted in the nodes' heartbeats: tests/faults/test_bus_identity.py."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from teleop_app.bus.node import ZENOH_LINKS
from teleop_app.bus.zenoh_refusals import Refusal, RefusalCounts, parse_line
from teleop_app.nodes.console import zenoh_refusals_of
from web.panels import NodeStatusRow, status_markdown

REPO = Path(__file__).resolve().parents[2]
ZID_A, ZID_B = "78269f2a39ba713d30a32b1c8dc46238", "accdfe1951091c827322b9012208e83f"
ACL = "\x1b[35mTRACE\x1b[0m rx-1 ThreadId(12) \x1b[2mzenoh::net::routing::interceptor::access_control\x1b[0m\x1b[2m:\x1b[0m "
SUBJECT = (f"2026-12-22T06:30:01.1Z {ACL}{ZID_A} on Interface(lo)+CertCommonName(console)+Username(console)+"
           f"Transport(Tls)+{ZID_A} is unauthorized to Put (ingress) on dexgen/r/teleop/command")
DROPPED = f"2026-12-22T06:30:01.2Z {ACL}Using cached result: {ZID_A} is unauthorized to Put (ingress) on dexgen/r/teleop/command"
LET_IN = f"2026-12-22T06:30:01.2Z {ACL}Using cached result: {ZID_B} is authorized to Put (ingress) on dexgen/r/teleop/command"
BAD_PASSWORD = ("2026-12-22T06:30:02Z \x1b[34mDEBUG\x1b[0m acc-0 ThreadId(05) zenoh_transport::unicast::establishment::accept: "
                "UsrPwd extension - Recv OpenSyn. Invalid password. at usrpwd.rs:424.")
NO_CREDENTIALS = ("2026-12-22T06:30:02Z DEBUG acc-0 ThreadId(05) zenoh_transport::unicast::establishment::accept: "
                  "UsrPwd extension - Recv InitSyn. Expected extension. at usrpwd.rs:1.")
NOT_TLS = ("2026-12-22T06:30:03Z WARN ThreadId(05) zenoh_link_tls::unicast: received corrupt message of type "
           "InvalidContentType. Hint: increase the system open file limit.")


def test_each_kind_of_line_is_read():
    assert parse_line(SUBJECT) == (ZID_A, "console")  # a cache line: it names the role, it drops nothing
    assert parse_line(DROPPED) == Refusal("acl", key="dexgen/r/teleop/command", action="Put", zid=ZID_A)
    assert parse_line(LET_IN) is None
    assert parse_line(BAD_PASSWORD) == Refusal("invalid_password")
    assert parse_line(NO_CREDENTIALS) == Refusal("no_credentials")
    assert parse_line(NOT_TLS) == Refusal("not_tls")
    assert parse_line("2026-12-22 INFO zenoh::net::runtime: Zenoh can be reached at tls/127.0.0.1:7447") is None


def test_counts_name_the_role_behind_the_sender(caplog):
    counts = RefusalCounts()
    counts.feed(DROPPED)  # before any line named it: counted under its zid
    for line in [SUBJECT, DROPPED, DROPPED, LET_IN, BAD_PASSWORD, NOT_TLS, NOT_TLS]:
        counts.feed(line)
    assert counts.acl() == {("dexgen/r/teleop/command", f"zid {ZID_A[:8]}"): 1,
                            ("dexgen/r/teleop/command", "console"): 2}
    assert counts.handshake() == {"invalid_password": 1, "not_tls": 2}
    assert "Zenoh refused a Put on dexgen/r/teleop/command from role console" in caplog.text


def test_the_console_names_what_a_node_refused():
    counters = {"teleop/command": {"accepted": 10, "zenoh_refused": {"console": 300}, "zenoh_refused_total": 300},
                ZENOH_LINKS: {"refused": {"invalid_password": 4}, "refused_total": 4}}
    refused = zenoh_refusals_of(counters)
    assert refused == {"teleop/command from console": 300, "link: invalid_password": 4}
    md = status_markdown([NodeStatusRow("robot", "ok", refused=refused), NodeStatusRow("retargeter", "ok")])
    assert "Zenoh refused: link: invalid_password ×4, teleop/command from console ×300" in md
    assert md.count("Zenoh refused") == 1  # only the node that refused something


def test_the_tap_passes_other_output_through_and_drops_zenohs_lines():
    code = ("import os, sys; from teleop_app.bus import zenoh_refusals as z; c = z.watch(); "
            "print('before', flush=True); os.write(1, (" + repr(NOT_TLS + "\n") + ").encode()); "
            "sys.stdout.write('last line, not flushed')")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60,
                         env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})
    assert out.returncode == 0, out.stderr
    assert out.stdout == "before\nlast line, not flushed"  # Zenoh's line counted, not printed; nothing lost at exit


def test_the_tap_passes_over_let_in_lines_and_counts_the_refusals_among_them():
    lines = "".join(line + "\n" for line in [SUBJECT, LET_IN, DROPPED, LET_IN, DROPPED])
    code = ("import os, sys, time; from teleop_app.bus import zenoh_refusals as z; c = z.watch(); "
            "os.write(1, " + repr(lines) + ".encode()); time.sleep(0.5); "
            "sys.stderr.write(repr(sorted(c.acl().items())))")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60,
                         env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})
    assert out.returncode == 0, out.stderr
    assert out.stdout == ""  # every line was Zenoh's: counted or passed over, none printed
    assert out.stderr.strip().endswith("[(('dexgen/r/teleop/command', 'console'), 2)]"), out.stderr
