"""Fault replay (`dexgen bench faults`): the safety promises of issue 16, measured against a running rig.

The robot and retargeter run as their own processes (the Launcher, as `dexgen run` starts them); this process is
the operator's glove (synthetic frames at 60 Hz), the consoles (app/config publishers, each a publisher session of
its own as a console process is), and a rogue peer. The nodes the robot rig does not run get a Launcher of their own:
a guidance process (fed robot state and commands by this process), `dexgen run --record`'s recorder, a recorder that
crashes at every start, a console process with an access token. Every fault reports what was measured — a reaction
in ms where there is one — and whether the promise held. Only what this process observes counts: messages on the bus
(robot/state, teleop/command, controller/action, the nodes' heartbeats with their reject counters), the launcher's
processes, the recording files, the console's HTTP and websocket answers.

One module per fault family, each with its issue-16 items: `ordering` (e-stop and ordering, item 1), `restarts` (2),
`limits` (limits and hold, 3-4), `degenerate` (degenerate messages, 5-7), `recorder` (recording and supervision,
8-10), `exposure` (11-13), `stale_input` (14), `docs_match` (15). `rig` is the harness they share with tests/faults/
(node processes, this process's glove, consoles and logs of what it hears); `report` the result records and text.
"""
from __future__ import annotations

import tempfile
from dataclasses import dataclass
from typing import Any, ClassVar

from teleop_app.benchmarks import with_targets
from teleop_app.benchmarks.faults import (
    degenerate,
    docs_match,
    exposure,
    limits,
    ordering,
    recorder,
    restarts,
    stale_input,
)
from teleop_app.benchmarks.faults.report import format_text, missed_items
from teleop_app.benchmarks.faults.rig import Rig

__all__ = ["Config", "format_text", "missed_items", "run"]


@dataclass
class Config:
    with_wrist: bool = True  # False: skip the mocap-wrist rig
    SHORT: ClassVar[dict] = {}  # under `dexgen bench all`: the same


def run(cfg: Config) -> dict[str, Any]:
    """Replay every fault of issue 16 on fresh rigs; returns per-fault results, one target per fault (held)."""
    results: list[dict[str, Any]] = []
    rig = Rig(with_arm=True)
    try:
        startup_s = rig.startup_s
        for fault in (ordering.fault_estop_after_console_restart, ordering.fault_estop_after_peer_huge_seq,
                      ordering.fault_estop_out_of_order, ordering.fault_release_by_unaware_console,
                      ordering.fault_stale_release_after_delay):
            results.append(fault(rig))
        results.append(docs_match.fault_docs_match_the_rig(rig))
        results.append(degenerate.fault_zero_wrist_quaternion(rig))
        results.append(exposure.fault_stranger_glove(rig))
        results.extend(stale_input.fault_glove_stops(rig))
        results.extend(restarts.fault_robot_restart(rig))
        results.append(limits.fault_arm_beyond_limits(rig))
        results.append(limits.fault_hold_with_assist_and_no_controller(rig))
    finally:
        rig.close()
    rig = Rig(with_arm=True, headless=True)
    try:
        results.append(restarts.fault_headless_robot_restart(rig))
    finally:
        rig.close()
    if cfg.with_wrist:
        results.append(limits.fault_wrist_beyond_workspace())
    results.extend(degenerate.fault_guidance_inputs())
    with tempfile.TemporaryDirectory(prefix="dexgen-faults-") as root:
        results.extend(recorder.fault_recorder_killed(root))
        results.append(recorder.fault_recorder_disk_full(root))
        results.append(recorder.fault_launcher_gives_up(root))
        results.extend(exposure.fault_console_exposure(root))
        results.append(exposure.fault_picker_symlinks(root))
    results.sort(key=lambda r: r["item"])
    held = sum(bool(r["held"]) for r in results)
    result = {"rig": "robot + retargeter processes (Launcher), this process as glove, consoles and peers; guidance, "
                     "recorder and console processes under their own Launcher; zenoh peer, tcp loopback",
              "startup_s": round(startup_s, 2), "faults": results, "measured": len(results), "held": held}
    result = with_targets(result, {r["fault"]: {"value": bool(r["held"]), "target": True, "met": bool(r["held"]),
                                                "item": r["item"]} for r in results})
    result["missed_items"] = missed_items(results)
    return result
