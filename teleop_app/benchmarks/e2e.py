"""End-to-end latency: a glove frame published on the bus -> the hand target applied in the robot node.

The real nodes run as separate processes over Zenoh (robot, retargeter, guidance, started by the Launcher on a
rig and ports of their own); this process is the glove program, in the rig's `input` slot, publishing synthetic
glove frames at 60 Hz. Two phases on the same processes:

* raw (app_config assist off): glove -> retargeter -> robot. For each glove frame: the first robot/applied record
  whose teleop command came from it.
* assisted (assist on): glove -> retargeter -> guidance (10 Hz, DexGen act()) -> robot. For each controller action
  applied: the glove frame its command came from. The wait for the next 10 Hz guidance tick is measured and
  subtracted (see docs/benchmarks.md for exactly which stamps).

Every stamp is time.monotonic_ns() (CLOCK_MONOTONIC is one clock for all processes on a host): this process
stamps the glove frame just before `put`; the nodes carry a `trace` map through teleop_command and
controller_action; the robot node (publish_applied=true) publishes robot/applied with the trace plus its own
arrival, applied and physics-step stamps.
"""
from __future__ import annotations

import logging
import os
import shutil
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from teleop_app import profiling
from teleop_app.benchmarks import ProcessBenchConfig, at_most, format_targets, ms_stats, with_targets
from teleop_app.benchmarks.zenoh_floor import ZenohFloor
from teleop_app.bus import Bus, find_free_base_port, keys
from teleop_app.launcher import LaunchConfig, Launcher, NodeSpec
from teleop_app.nodes.lifecycle import NODE_SWITCH_INTERVAL_S, Pacer
from teleop_app.topology import NODE_TABLE, TopologyConfig
from web.settings import ConsoleSettings

log = logging.getLogger(__name__)

RAW_P99_TARGET_MS = 5.0
# From a camera t0 is the capture, so the raw path includes the hand tracking: the camera issue's p99 ≤ 50 ms.
CAMERA_RAW_P99_TARGET_MS = 50.0
ASSISTED_P99_TARGET_MS = 30.0
# Each raw stage (p50) over the work it must do, measured in the same run: the retargeter's stage over its
# retarget() + wrist IK; each transit over plain Zenoh one way (half its round trip).
STAGE_RATIO_TARGET = 2.0
GLOVE_RATE_HZ = 60.0
OBJECT = "cube_large"


def raw_target_ms(camera_video: str) -> float:
    """The raw path's p99 target: glove frame -> applied ≤ 5 ms, or from a camera capture -> applied ≤ 50 ms."""
    return CAMERA_RAW_P99_TARGET_MS if camera_video else RAW_P99_TARGET_MS


def _stats(values_ns: list[int] | np.ndarray) -> dict[str, float]:
    return ms_stats(np.asarray(values_ns, dtype=np.float64) / 1e6)


def _glove_frames(rate_hz: float):
    """Synthetic operator frames (the demo script, looping) as bus messages without t_s/seq."""
    # deferred: they pull in mujoco, which importing this module does not need
    from teleop_app.glove.scripts import named_script
    from teleop_app.glove.synthetic import SyntheticGloveConfig, SyntheticSource

    src = SyntheticSource(named_script("demo", loop=True), SyntheticGloveConfig(rate_hz=rate_hz, source="bench:e2e"))
    k = 0
    while True:
        yield src.sample(k / rate_hz, seq=k, t_s=0.0).to_message()
        k += 1


class _Glove:
    """Publishes glove frames at rate_hz from a thread; remembers each frame's publish stamp and phase."""

    def __init__(self, bus: Bus, rate_hz: float) -> None:
        self.pub = bus.publisher(keys.GLOVE_FRAME)
        self.rate_hz = rate_hz
        self.sent_ns: dict[int, int] = {}
        self.phase: dict[int, str] = {}
        self.current_phase = "warmup"
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="e2e-glove", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        frames = _glove_frames(self.rate_hz)
        pacer = Pacer(self.rate_hz)
        seq = 0
        while not self._stop.is_set():
            msg = next(frames)
            msg["seq"], msg["t_s"] = seq, time.time()
            self.phase[seq] = self.current_phase
            t0 = time.monotonic_ns()
            self.pub.put(msg)
            self.sent_ns[seq] = t0
            seq += 1
            self._stop.wait(pacer.delay())

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


class _CameraGlove(_Glove):
    """The camera input instead of the synthetic operator: a hand video tracked in real time (MediaPipe), each
    frame published as soon as it is tracked; its `sent_ns` is the capture (the decoded image in hand), so the
    figures include tracking. The input node polls at 4x the frame rate, which can add up to a quarter frame."""

    def __init__(self, bus: Bus, video: str) -> None:
        # deferred: it pulls in mujoco, which importing this module does not need
        from teleop_app.glove.camera import CameraConfig, CameraSource

        self.source = CameraSource(CameraConfig(video=video, loop=True))
        super().__init__(bus, self.source.rate_hz)

    def _run(self) -> None:
        wall_offset_s = time.time() - time.monotonic()
        while not self._stop.is_set():
            frame = self.source.next_frame(time.monotonic())
            if frame is None:
                self._stop.wait(0.001)
                continue
            msg = frame.to_message()
            msg["t_s"] = frame.t_s + wall_offset_s
            self.phase[frame.seq] = self.current_phase
            self.sent_ns[frame.seq] = int(frame.t_s * 1e9)  # CameraSource stamps time.monotonic() at capture
            self.pub.put(msg)

    def stop(self) -> None:
        super().stop()
        self.source.close()


@dataclass
class Config(ProcessBenchConfig):
    """`secure`: the rig's bus identity; `profile`: the bench and every node process."""
    seconds_raw: float = 20.0  # measured seconds, assist off
    seconds_assisted: float = 30.0  # measured seconds, assist on (0 skips the path and the guidance process)
    warmup_s: float = 2.0
    start_timeout_s: float = 90.0
    rate_hz: float = GLOVE_RATE_HZ
    with_arm: bool = True  # False: mocap wrist instead of the Panda
    checkpoint: str = ""  # guidance checkpoint folder ("" = the shipped one)
    camera_video: str = ""  # glove frames from this hand video, tracked in real time (capture -> applied)
    SHORT: ClassVar[dict] = {"seconds_raw": 10.0, "seconds_assisted": 20.0}  # under `dexgen bench all`


def run(cfg: Config) -> dict[str, Any]:
    """Start robot, retargeter and guidance processes, publish glove frames, time both paths; returns figures."""
    seconds_raw, seconds_assisted, warmup_s = cfg.seconds_raw, cfg.seconds_assisted, cfg.warmup_s
    start_timeout_s, rate_hz, with_arm = cfg.start_timeout_s, cfg.rate_hz, cfg.with_arm
    checkpoint, camera_video = cfg.checkpoint, cfg.camera_video
    profile_dir = profiling.activate(cfg.profile_dir) if cfg.profile else None  # the node processes inherit it
    creds = tempfile.mkdtemp(prefix="dexgen-e2e-") if cfg.secure != "off" else None
    topo = TopologyConfig(rig=f"e2e{os.getpid()}", base_port=find_free_base_port(len(NODE_TABLE)),
                          secure=creds is not None, tls=cfg.secure == "tls", credentials_home=creds)
    arm = "true" if with_arm else "false"
    nodes = [
        NodeSpec("robot", [f"world.object_name={OBJECT}", f"world.with_arm={arm}", "publish_applied=true"]),
        NodeSpec("retargeter", [f"with_arm={arm}"]),
    ]
    if seconds_assisted > 0:
        nodes.append(NodeSpec("guidance", [f"guidance.checkpoint={checkpoint}"] if checkpoint else []))
    launcher = Launcher(LaunchConfig(nodes=nodes, topology=topo, restart=False, log_level="WARNING"))
    applied: list[tuple[str, dict[str, Any]]] = []
    lock = threading.Lock()

    def on_applied(msg: dict[str, Any]) -> None:
        with lock:
            applied.append((msg["source"], msg["trace"]))

    launcher.start()
    switch_interval = sys.getswitchinterval()
    sys.setswitchinterval(NODE_SWITCH_INTERVAL_S)  # this process is the input node: it runs as a node process does
    bus = Bus(topo.bus_for("input"), node="input")  # the glove program's slot in the rig's table
    # The settings come from a console: on a secured rig only that role may put app/config.
    console_bus = Bus(topo.bus_joining("console"), node="bench-console") if topo.secure else bus
    glove = _CameraGlove(bus, camera_video) if camera_video else _Glove(bus, rate_hz)
    floor = ZenohFloor(cfg.secure)  # plain Zenoh one way, sampled during the raw phase
    floor_result: dict[str, Any] = {}
    t_start = time.monotonic()
    try:
        bus.subscribe(keys.ROBOT_APPLIED, on_applied)
        cfg_pub = console_bus.publisher(keys.APP_CONFIG)

        def config(assist: bool) -> None:
            cfg_pub.publish(**ConsoleSettings(assist=assist, guidance_strength=1.0, input_source="live",
                                              object_name=OBJECT).app_config_fields(extra_fields=()))

        def wait_for(source: str, what: str) -> None:
            deadline = time.monotonic() + start_timeout_s
            while time.monotonic() < deadline:
                config(source == "controller")  # re-sent: a node that started late still gets it
                with lock:
                    if any(s == source for s, _ in applied[-50:]):
                        return
                if not launcher.poll():
                    raise RuntimeError("the node processes exited")
                time.sleep(0.25)
            raise RuntimeError(f"no {what} applied by the robot within {start_timeout_s:.0f} s")

        glove.start()
        wait_for("teleop", "raw teleop command")
        startup_s = time.monotonic() - t_start
        phases = (("raw", False, seconds_raw), ("assisted", True, seconds_assisted))
        floor.start()
        for phase, assist, seconds in (p for p in phases if p[2] > 0):
            glove.current_phase = "warmup"
            config(assist)
            wait_for("controller" if assist else "teleop", f"{phase} command")
            time.sleep(warmup_s)
            glove.current_phase = phase
            if phase == "raw":
                floor.reset()
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                time.sleep(0.5)
                config(assist)
            if phase == "raw":
                floor_result = floor.stop()
            glove.current_phase = "cooldown"
            time.sleep(0.5)  # let the last frames of the phase arrive
    finally:
        glove.stop()
        if not floor_result:
            floor_result = floor.stop()
        if console_bus is not bus:
            console_bus.close()
        bus.close()
        launcher.shutdown()
        sys.setswitchinterval(switch_interval)
        if creds is not None:
            shutil.rmtree(creds, ignore_errors=True)
    with lock:
        records = list(applied)
    result = {
        "transport": "zenoh peer, tcp loopback; robot, retargeter, guidance each its own process",
        "clock": "time.monotonic_ns() (one host)",
        "glove_rate_hz": glove.rate_hz,
        "glove": f"camera: {os.path.basename(camera_video)} tracked in real time, t0 = capture" if camera_video
                 else "synthetic operator, t0 = publish",
        "with_arm": with_arm,
        "startup_s": round(startup_s, 2),
        "secure": cfg.secure,
        "raw": _raw(records, glove, seconds_raw),
        "assisted": _assisted(records, glove, seconds_assisted),
        "zenoh": floor_result,
    }
    targets = {}  # a path that was not run states no target
    if seconds_raw > 0:
        raw = result["raw"]
        targets["raw_p99_ms"] = at_most(raw["total"]["p99_ms"], raw_target_ms(camera_video))
        result["ratios"] = ratios = _ratios(raw, floor_result.get("one_way_p50_us"))
        targets.update({name: at_most(value, STAGE_RATIO_TARGET) for name, value in ratios.items()
                        if not (camera_video and name == "glove_transit_over_zenoh")})  # that one holds tracking
    if seconds_assisted > 0:
        targets["assisted_p99_ms"] = at_most(result["assisted"]["total"]["p99_ms"], ASSISTED_P99_TARGET_MS)
    if profile_dir is not None:
        profiling.dump(profile_dir, "bench")
        result["profile"] = profiling.summarize(profile_dir)
    return with_targets(result, targets)


def _ratio(num: float | None, den: float | None) -> float | None:
    return None if num is None or not den else round(num / den, 2)


def _ratios(raw: dict[str, Any], one_way_us: float | None) -> dict[str, float | None]:
    """Each stage of the raw path over the work it must do, p50s of the same run: the retargeter's stage over its
    retarget() + wrist IK, each transit over plain Zenoh one way."""
    one_way_ms = None if one_way_us is None else one_way_us / 1e3
    return {
        "retarget_over_work": _ratio(raw["retarget"]["p50_ms"], raw["retarget_work"]["p50_ms"]),
        "glove_transit_over_zenoh": _ratio(raw["glove_transit"]["p50_ms"], one_way_ms),
        "command_transit_over_zenoh": _ratio(raw["command_transit"]["p50_ms"], one_way_ms),
    }


def _raw(records: list[tuple[str, dict[str, Any]]], glove: _Glove, seconds: float) -> dict[str, Any]:
    first: dict[int, dict[str, Any]] = {}  # glove seq -> trace of its first application
    for source, tr in records:
        g = tr.get("glove_seq")
        if source != "teleop" or g is None or glove.phase.get(g) != "raw" or g not in glove.sent_ns:
            continue
        if g not in first or tr["applied_ns"] < first[g]["applied_ns"]:
            first[g] = tr
    sent = sum(1 for p in glove.phase.values() if p == "raw")
    t0 = {g: glove.sent_ns[g] for g in first}
    col = {k: [] for k in ("total", "glove_to_command", "glove_transit", "retarget", "retarget_wake",
                           "retarget_work", "command_to_applied", "command_transit", "robot_wake", "robot_apply",
                           "applied_to_step")}
    for g, tr in first.items():
        col["total"].append(tr["applied_ns"] - t0[g])
        col["glove_to_command"].append(tr["command_ns"] - t0[g])
        col["glove_transit"].append(tr["glove_rx_ns"] - t0[g])
        col["retarget"].append(tr["command_ns"] - tr["glove_rx_ns"])
        col["command_to_applied"].append(tr["applied_ns"] - tr["command_ns"])
        col["command_transit"].append(tr["rx_ns"] - tr["command_ns"])
        col["applied_to_step"].append(tr["step_ns"] - tr["applied_ns"])
        if "loop_ns" in tr:  # the nodes' own breakdown (a build without these stamps leaves them out)
            col["retarget_wake"].append(max(0, tr["loop_ns"] - tr["glove_rx_ns"]))
            col["retarget_work"].append(tr["work_ns"])
        if "decide_ns" in tr:
            col["robot_wake"].append(max(0, tr["decide_ns"] - tr["rx_ns"]))
            col["robot_apply"].append(tr["applied_ns"] - tr["decide_ns"])
    out: dict[str, Any] = {"path": "glove -> retargeter -> robot (assist off)", "seconds": seconds,
                           "frames_sent": sent, "frames_applied": len(first)}
    out.update({k: _stats(v) for k, v in col.items()})
    return out


def _assisted(records: list[tuple[str, dict[str, Any]]], glove: _Glove, seconds: float) -> dict[str, Any]:
    col = {k: [] for k in ("total", "total_with_tick_wait", "from_tick", "glove_to_command", "command_transit",
                           "tick_wait", "command_to_action", "action_to_applied", "applied_to_step")}
    for source, tr in records:
        g = tr.get("glove_seq")
        if source != "controller" or g is None or glove.phase.get(g) != "assisted" or g not in glove.sent_ns:
            continue
        t0 = glove.sent_ns[g]
        # The frame's first command was ready at frame_command_ns; the guidance picked up a command carrying it at
        # tick_ns. Waiting = time a repeat command sat before the tick + (tick start - that command's arrival).
        wait = (tr["command_ns"] - tr["frame_command_ns"]) + (tr["tick_ns"] - tr["command_rx_ns"])
        col["total_with_tick_wait"].append(tr["applied_ns"] - t0)
        col["total"].append(tr["applied_ns"] - t0 - wait)
        col["tick_wait"].append(wait)
        col["from_tick"].append(tr["applied_ns"] - tr["tick_ns"])
        col["glove_to_command"].append(tr["frame_command_ns"] - t0)
        col["command_transit"].append(tr["command_rx_ns"] - tr["command_ns"])
        col["command_to_action"].append(tr["action_ns"] - tr["tick_ns"])
        col["action_to_applied"].append(tr["applied_ns"] - tr["action_ns"])
        col["applied_to_step"].append(tr["step_ns"] - tr["applied_ns"])
    out: dict[str, Any] = {"path": "glove -> retargeter -> guidance (10 Hz) -> robot (assist on)",
                           "seconds": seconds, "actions_applied": len(col["total"])}
    out.update({k: _stats(v) for k, v in col.items()})
    return out


def format_text(result: dict[str, Any]) -> str:
    lines = [f"startup {result['startup_s']} s, glove {result['glove_rate_hz']} Hz, arm {result['with_arm']}, "
             f"secure {result['secure']}"]
    for path in ("raw", "assisted"):
        r = result[path]
        n = r.get("frames_applied", r.get("actions_applied"))
        lines.append(f"[{path}] {r['path']}: {n} samples")
        for k, v in r.items():
            if isinstance(v, dict):
                lines.append(f"  {k:22s} p50 {v['p50_ms']}  p99 {v['p99_ms']}  max {v['max_ms']} ms")
    z = result.get("zenoh") or {}
    if z:
        lines.append(f"plain Zenoh (same run): round trip p50 {z['rtt']['p50_us']} / p99 {z['rtt']['p99_us']} us, "
                     f"one way p50 {z['one_way_p50_us']} us")
    lines.append(format_targets(result))
    return "\n".join(lines)

