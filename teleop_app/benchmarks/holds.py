"""Holds under load: the app as `dexgen run` starts it, the console open in Chromium and one CPU-bound process beside
it; how often the robot holds for want of a fresh hand command, per reason, assist off and then on.

The rig is this bench's own (rig `bench-holds`, free ports, a console port of its own), secured like `dexgen run`'s.
This process starts the load itself: headless Chromium (SwiftShader, as the browser tests run it) on the console's
page, and one Python busy loop. It reads robot/state's `stale_holds` and `safety.stale_causes` at the start and end
of each phase (assist set through the page's own checkbox, as an operator would), the load average every second, the
robot's simulated time (how far it fell behind real time) and each process's CPU time from /proc; per phase the
action-age budget (`ActionAges`) and the console's status; then the page's E-STOP reaction (`estop_reactions`).
"""
from __future__ import annotations

import argparse
import logging
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from teleop_app.benchmarks import UsageError, at_least, at_most, with_targets
from teleop_app.benchmarks.console import CHROMIUM, CHROMIUM_ARGS
from teleop_app.bus import Bus, find_free_base_port, keys
from teleop_app.launcher import LaunchConfig, Launcher
from teleop_app.topology import NODE_TABLE, TopologyConfig

log = logging.getLogger(__name__)

ASSIST_OFF_TARGET_PER_MIN = 1.0
ASSIST_ON_TARGET_PER_MIN = 5.0
# A phase the robot spends holding has few hold *onsets*: it must also have followed the operator most of the time.
FOLLOWED_TARGET = 0.9
_BUSY_LOOP = "while True: pass"


@dataclass
class Config:
    seconds: float = 120.0  # measured seconds per phase (assist off, then assist on)
    settle_s: float = 10.0  # after each assist switch, before counting
    start_timeout_s: float = 180.0  # app up, task set up, page drawn
    busy_processes: int = 1  # CPU-bound processes started beside the app (the "one CPU-bound process")
    browser: bool = True  # the console open in headless Chromium
    viewport: tuple[int, int] = (960, 600)
    rig: str = "bench-holds"
    # The app's nodes each in a session of their own (LaunchConfig.own_sessions, the default): false measures them
    # sharing the launcher's, as before 2026-12-22. The busy loop is a program of another terminal: its own session.
    own_sessions: bool = True
    # `dexgen run --set` items for the app, e.g. ["guidance.command_motion=fk", "guidance.command_filter=0",
    # "guidance.command_squeeze=0"] (the FK offset): the holds of another controller setting
    app_set: tuple[str, ...] = ()
    # After the phases (assist on, the load still running): the page's E-STOP clicked this often, each released
    # again; the time from the click to the robot's first `estop` state (what the load, and the console's priority
    # and frame pacing, cost the page's e-stop).
    estop_presses: int = 5
    # console node overrides, e.g. ["nice=10"] (a lower CPU priority, ConsoleNodeConfig.nice) or ["render_min_hz=10"]
    console_set: tuple[str, ...] = ()
    SHORT: ClassVar[dict] = {"seconds": 60.0}


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process and its children that were waited for (/proc/PID/stat)."""
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(f[11]) + int(f[12]) + int(f[13]) + int(f[14])) / os.sysconf("SC_CLK_TCK")


def _descendants(pid: int) -> list[int]:
    children: dict[int, list[int]] = {}
    for p in os.listdir("/proc"):
        if p.isdigit():
            try:
                ppid = int(Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            children.setdefault(ppid, []).append(int(p))
    out, todo = [], list(children.get(pid, []))
    while todo:
        q = todo.pop()
        out.append(q)
        todo += children.get(q, [])
    return out


def _counts(state: dict[str, Any]) -> tuple[int, dict[str, int]]:
    causes = (state.get("safety") or {}).get("stale_causes") or {}
    return int(state.get("stale_holds") or 0), {c: int(v.get("holds", 0)) for c, v in causes.items()}


class ActionAges:
    """Where an assisted hand command's 200 ms go, from every controller/action this process hears (one host, one
    monotonic clock): the command's glove-frame age when the guidance tick took it, the tick's work, the transit,
    the gap until the next action replaces it, and the frame's age just before that (what the robot's stale rule
    judges: past 200 ms the robot holds)."""

    def __init__(self) -> None:
        self.rows: list[tuple[int, float, dict[str, Any]]] = []

    def on_action(self, msg: dict[str, Any]) -> None:  # a Zenoh thread: append only
        self.rows.append((time.monotonic_ns(), float(msg.get("glove_age_s") or 0.0), msg.get("trace") or {}))

    def mark(self) -> int:
        return len(self.rows)

    def budget(self, start: int) -> dict[str, Any]:
        """p50 / p99 / max (ms) of each part for the actions since `start`, and the share whose frame passed 200 ms
        before the next action came."""
        rows = self.rows[start:]
        parts: dict[str, list[float]] = {"input_age_at_tick": [], "work": [], "transit": [], "gap": [],
                                         "age_at_next": []}
        for (rx, age, tr), nxt in zip(rows, rows[1:] + [None]):
            if not {"command_rx_ns", "tick_ns", "action_ns"} <= tr.keys():
                continue
            work_ms = (tr["action_ns"] - tr["tick_ns"]) / 1e6
            parts["work"].append(work_ms)
            parts["input_age_at_tick"].append(age * 1e3 - work_ms)
            parts["transit"].append((rx - tr["action_ns"]) / 1e6)
            if nxt is not None:
                gap_ms = (nxt[0] - rx) / 1e6
                parts["gap"].append(gap_ms)
                parts["age_at_next"].append(age * 1e3 + parts["transit"][-1] + gap_ms)
        out: dict[str, Any] = {"actions": len(rows)}
        for name, v in parts.items():
            if v:
                out[f"{name}_ms"] = {"p50": round(float(np.percentile(v, 50)), 1),
                                     "p99": round(float(np.percentile(v, 99)), 1), "max": round(float(max(v)), 1)}
        ages = parts["age_at_next"]
        out["share_past_200ms"] = round(sum(a > 200.0 for a in ages) / len(ages), 3) if ages else None
        return out


class SourceChanges:
    """Each change of robot/state's command_source, stamped on arrival (monotonic ns)."""

    def __init__(self) -> None:
        self.rows: list[tuple[int, str]] = []
        self._last: str | None = None

    def on_state(self, msg: dict[str, Any]) -> None:  # a Zenoh thread
        src = str(msg.get("command_source"))
        if src != self._last:
            self._last = src
            self.rows.append((time.monotonic_ns(), src))

    def wait_for(self, pred, since: int, timeout_s: float) -> int | None:
        """Arrival (ns) of the first change from index `since` on whose source satisfies pred, or None."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for t, src in self.rows[since:]:
                if pred(src):
                    return t
            time.sleep(0.002)
        return None


def estop_reactions(page, changes: SourceChanges, presses: int) -> dict[str, Any]:
    """Click the page's E-STOP `presses` times (released in between): click -> first robot `estop` state, ms."""
    ms: list[float] = []
    click_ms: list[float] = []  # the click event's dispatch into the page (Playwright's round trip)
    missed = 0
    errors: list[str] = []
    for _ in range(presses):
        mark = len(changes.rows)
        t0 = time.monotonic_ns()
        try:
            # The click event itself, as the page gets it; Playwright's click() would also wait for the page to be
            # stable and for navigations, which at this load takes seconds and is the harness, not the operator.
            page.get_by_role("button", name="E-STOP (hold hand and arm)").dispatch_event("click", timeout=10000)
            click_ms.append((time.monotonic_ns() - t0) / 1e6)
            t = changes.wait_for(lambda src: src == "estop", mark, 10.0)
            if t is None:
                missed += 1
            else:
                ms.append((t - t0) / 1e6)
            mark = len(changes.rows)
            page.get_by_role("button", name="Release e-stop").dispatch_event("click", timeout=10000)
            changes.wait_for(lambda src: src != "estop", mark, 10.0)
        except Exception as exc:  # noqa: BLE001 - a press the page did not take is a miss, the phases' figures stay
            missed += 1
            errors.append(str(exc).splitlines()[0][:200])
        time.sleep(1.0)
    return {"presses": presses, "missed": missed, "errors": errors,
            "click_call_ms": {"p50": round(float(np.median(click_ms)), 1), "max": round(float(max(click_ms)), 1)}
            if click_ms else None,
            "click_to_estop_ms": {"p50": round(float(np.median(ms)), 1), "max": round(float(max(ms)), 1)}
            if ms else None}


class _Processes:
    """CPU seconds per named process group (each node, the browser, the busy loops) between two snapshots."""

    def __init__(self, groups: dict[str, list[int]]) -> None:
        self.groups = groups

    def snapshot(self) -> dict[str, float]:
        return {name: sum(_cpu_s(p) for p in pids) for name, pids in self.groups.items()}


def app_args(port: int, base_port: int, rig: str, app_set: tuple[str, ...] = ()) -> argparse.Namespace:
    from teleop_app.commands.run import add_arguments

    p = argparse.ArgumentParser()
    add_arguments(p)
    sets = [a for item in app_set for a in ("--set", item)]
    return p.parse_args(["--port", str(port), "--base-port", str(base_port), "--rig", rig, *sets])


def run(cfg: Config) -> dict[str, Any]:
    """Start the app, the browser and the busy loop; count holds per minute assist off, then on."""
    if cfg.browser and not Path(CHROMIUM).exists():
        raise UsageError(f"{CHROMIUM} is missing (make browser-deps)")
    from teleop_app.commands.run import build_nodes, guidance_overrides_problem

    problem = guidance_overrides_problem(list(cfg.app_set), "")
    if problem:
        raise UsageError(f"app_set: {problem}")

    topo = TopologyConfig(rig=cfg.rig, base_port=find_free_base_port(len(NODE_TABLE)))
    port = find_free_base_port(1)  # the console's page
    nodes = build_nodes(app_args(port, topo.base_port, cfg.rig, cfg.app_set))
    for spec in nodes:  # each run from the app's defaults: not the settings (assist on) a previous run's console saved
        if spec.name == "console":
            spec.overrides += ["state_file=", *cfg.console_set]
        if spec.name == "robot":  # nor a previous run's e-stop: this rig's latch is kept in memory only
            spec.overrides.append("estop_state_file=")
    launcher = Launcher(LaunchConfig(nodes=nodes, topology=topo, restart=False, log_level="WARNING",
                                     own_sessions=cfg.own_sessions))
    busy: list[subprocess.Popen] = []
    t_start = time.monotonic()
    launcher.start()
    bus = Bus(topo.bus_for("recorder"), node="recorder")  # a listener in the slot no node of the app takes
    states = bus.latest(keys.ROBOT_STATE)
    actions = ActionAges()
    bus.subscribe(keys.CONTROLLER_ACTION, actions.on_action)
    changes = SourceChanges()
    bus.subscribe(keys.ROBOT_STATE, changes.on_state)
    console_health = bus.latest(keys.health("console"))  # its status names its frame rate
    pw = browser = None
    try:
        page = None
        if cfg.browser:
            from playwright.sync_api import sync_playwright

            pw = sync_playwright().start()
            browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": cfg.viewport[0], "height": cfg.viewport[1]})
            _open(page, f"http://127.0.0.1:{port}/", t_start + cfg.start_timeout_s, launcher)
        _wait_task_ready(states, t_start + cfg.start_timeout_s, launcher)
        startup_s = time.monotonic() - t_start
        for _ in range(cfg.busy_processes):
            busy.append(subprocess.Popen([sys.executable, "-c", _BUSY_LOOP], start_new_session=True))
        groups = {name: [p.pid] for name, p in launcher.procs.items()}
        if browser is not None:
            groups["chromium"] = [p for p in _descendants(os.getpid()) if p not in {b.pid for b in busy}
                                  and p not in {q.pid for q in launcher.procs.values()}]
        groups["busy_loop"] = [b.pid for b in busy]
        procs = _Processes(groups)
        phases = {}
        for name, assist in (("assist_off", False), ("assist_on", True)):
            _set_assist(page, assist, states, time.monotonic() + 60.0)
            time.sleep(cfg.settle_s)
            mark = actions.mark()
            phases[name] = measure(states, procs, cfg.seconds)
            phases[name]["action_age_budget"] = actions.budget(mark)
            phases[name]["console_status"] = str((console_health.get(2.0) or {}).get("status"))
            log.info("bench holds: %s: %s", name, phases[name])
        estop = estop_reactions(page, changes, cfg.estop_presses) if page is not None and cfg.estop_presses else None
    finally:
        for b in busy:
            b.kill()
            b.wait()
        if browser is not None:
            browser.close()
        if pw is not None:
            pw.stop()
        bus.close()
        launcher.shutdown()
    result = {
        "load": f"the app (robot, input, retargeter, guidance, console), console open in headless Chromium: "
                f"{cfg.browser}, {cfg.busy_processes} CPU-bound process(es); {os.cpu_count()} CPUs",
        "own_sessions": cfg.own_sessions,
        "seconds_per_phase": cfg.seconds,
        "startup_s": round(startup_s, 1),
        **phases,
        "estop": estop,
    }
    return with_targets(result, {
        "assist_off_holds_per_min": at_most(phases["assist_off"]["holds_per_min"], ASSIST_OFF_TARGET_PER_MIN),
        "assist_on_holds_per_min": at_most(phases["assist_on"]["holds_per_min"], ASSIST_ON_TARGET_PER_MIN),
        **{f"{name}_followed_fraction": at_least(phases[name]["followed_fraction"], FOLLOWED_TARGET)
           for name in phases},
    })


def _open(page, url: str, deadline: float, launcher: Launcher) -> None:
    while True:
        try:
            page.goto(url, timeout=10000)
            page.wait_for_selector("#dexgen-assist-banner", timeout=max(1000, (deadline - time.monotonic()) * 1e3))
            return
        except Exception as exc:  # noqa: BLE001 - the console may not listen yet: try again until the deadline
            if time.monotonic() > deadline or not launcher.poll():
                raise RuntimeError(f"the console page did not come up ({exc})") from exc
            time.sleep(1.0)


def _wait_task_ready(states, deadline: float, launcher: Launcher) -> None:
    """Until the robot reports its task set up and follows the operator's commands (not holding)."""
    while time.monotonic() < deadline:
        s = states.get(1.0)
        if s is not None and not (s.get("scene") or {}).get("pending") and s.get("command_source") == "teleop":
            return
        if not launcher.poll():
            raise RuntimeError("the app's node processes exited")
        time.sleep(0.5)
    raise RuntimeError("the robot did not follow teleop commands within the start timeout")


def _set_assist(page, assist: bool, states, deadline: float) -> None:
    """The page's "DexGen assist" checkbox, as an operator sets it; then until the robot has taken that app_config
    (its config_seq moved on) and, while the deadline allows, executes that source (assist on: the controller)."""
    before = ((states.get(1.0) or {}).get("safety") or {}).get("config_seq", -1)
    if page is not None:
        box = page.get_by_label("DexGen assist")
        if box.is_checked() != assist:
            (box.check if assist else box.uncheck)(timeout=60000)
    taken = False
    want = "controller" if assist else "teleop"
    while time.monotonic() < deadline:
        s = states.get(1.0) or {}
        taken = taken or (s.get("safety") or {}).get("config_seq", -1) > before or page is None
        if taken and s.get("command_source") == want:
            return
        time.sleep(0.25)
    if not taken:
        raise RuntimeError(f"the robot never took the assist {'on' if assist else 'off'} setting from the page")
    log.warning("bench holds: assist %s taken, but the robot does not execute %r commands yet; measuring anyway",
                "on" if assist else "off", want)


def measure(states, procs: _Processes, seconds: float) -> dict[str, Any]:
    s0 = states.get(1.0)
    if s0 is None:
        raise RuntimeError("no robot state at the start of a phase")
    t0, cpu0, (holds0, causes0) = time.monotonic(), procs.snapshot(), _counts(s0)
    loads, sources, next_load = [], {}, t0
    while time.monotonic() - t0 < seconds:
        time.sleep(0.1)
        if time.monotonic() >= next_load:
            loads.append(os.getloadavg()[0])
            next_load += 1.0
        s = states.get(1.0)
        src = "no state" if s is None else str(s.get("command_source"))
        sources[src] = sources.get(src, 0) + 1
    s1 = states.get(1.0)
    if s1 is None:
        raise RuntimeError("no robot state at the end of a phase")
    wall = time.monotonic() - t0
    cpu1, (holds1, causes1) = procs.snapshot(), _counts(s1)
    minutes = wall / 60.0
    by_reason = {c: round((n - causes0.get(c, 0)) / minutes, 2) for c, n in causes1.items() if n > causes0.get(c, 0)}
    late = {c: v.get("late") for c, v in ((s1.get("safety") or {}).get("stale_causes") or {}).items()}
    cores = {k: round((cpu1[k] - cpu0[k]) / wall, 2) for k in cpu1}
    return {
        "holds": holds1 - holds0,
        "holds_per_min": round((holds1 - holds0) / minutes, 2),
        "per_min_by_reason": by_reason,
        "late_node_by_reason": {c: late.get(c) for c in by_reason},
        "load_avg_1min": {"median": round(float(np.median(loads)), 2), "max": round(float(max(loads)), 2)},
        "robot_sim_per_wall": round((float(s1["sim_time_s"]) - float(s0["sim_time_s"])) / wall, 3),
        "cpu_cores": cores,
        "cpu_cores_ours": round(sum(cores.values()), 2),  # the rest of the machine's cores went to other jobs
        "robot_state_source_samples": sources,  # robot/state's command_source, sampled at 10 Hz
        "followed_fraction": round(sum(n for k, n in sources.items() if k != "hold" and k != "no state")
                                   / max(1, sum(sources.values())), 3),
    }
