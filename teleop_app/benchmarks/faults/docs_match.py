"""Docs match the rig (issue 16 item 15): a client written from docs/bus.md alone finds the running topology's ports
and every field it receives documented; `doc_table` reads those markdown tables (tests/faults/ reads them too)."""
from __future__ import annotations

import re
import time
from typing import Any

from teleop_app.benchmarks.faults.report import fault_result
from teleop_app.benchmarks.faults.rig import Rig
from teleop_app.bus.config import DEFAULT_BASE_PORT
from teleop_app.topology import NODE_TABLE
from teleop_app.trials.provenance import REPO_ROOT


def doc_table(text: str, first_header: str) -> list[list[str]]:
    """The rows of the markdown table whose header row starts with `| first_header |`."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"| {first_header} |"))
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows


def fault_docs_match_the_rig(rig: Rig) -> dict[str, Any]:
    """A client written from docs/bus.md alone: its port table (relative to the base port) is the running rig's
    topology, and every field of the robot/state and teleop/command messages received (and every contacts key) is
    documented."""
    text = (REPO_ROOT / "docs" / "bus.md").read_text()
    ports = doc_table(text, "node")
    mismatched = []
    for node, listens, dials in ports:
        if node not in NODE_TABLE:
            mismatched.append(node)
            continue
        cfg = rig.topo.bus_for(node)
        shift = rig.topo.base_port - DEFAULT_BASE_PORT
        documented = [] if dials == "—" else [int(p) + shift for p in dials.split(",")]
        if cfg.listen != [f"tcp/{listens.rsplit(':', 1)[0]}:{int(listens.rsplit(':', 1)[1]) + shift}"] \
                or [int(e.rsplit(":", 1)[1]) for e in cfg.connect] != documented:
            mismatched.append(node)
    missing_nodes = sorted(set(NODE_TABLE) - {r[0] for r in ports})
    rows = {re.match(r"`(\w+)`", r[0]).group(1): set(re.findall(r"`(\w+)`", r[1]))
            for r in doc_table(text, "schema (topic)")}
    rig.console("console").send(estop=False, assist=False)
    rig.glove.resume()
    rig.wait_following()
    deadline = time.monotonic() + 5.0  # the robot follows; this bus's own link to the retargeter may come later
    while not rig.log.since(0.0, commands=True) and time.monotonic() < deadline:
        time.sleep(0.05)
    state = rig.log.latest() or {}
    command = next((m for _, m in reversed(rig.log.since(0.0, commands=True))), {})
    undocumented = sorted(f"robot_state.{k}" for k in set(state) - {"schema", "v"} - rows.get("robot_state", set()))
    undocumented += sorted(f"teleop_command.{k}" for k in set(command) - {"schema", "v"}
                           - rows.get("teleop_command", set()))
    contacts_doc = {re.match(r"`(\w+)`", r[0]).group(1) for r in doc_table(text, "key")}
    contacts = set(state.get("contacts") or {})
    held = bool(state) and bool(command) and not mismatched and not missing_nodes and not undocumented \
        and contacts == contacts_doc
    return fault_result(15, "docs_match_the_rig", "docs/bus.md's port table is the running topology; every field "
                        "received on robot/state and teleop/command, and every contacts key, is documented", held, None,
                        ports_mismatched=mismatched + missing_nodes, undocumented_fields=undocumented,
                        contacts_undocumented=sorted(contacts - contacts_doc),
                        contacts_documented_not_sent=sorted(contacts_doc - contacts))
