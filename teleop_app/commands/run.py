"""`dexgen run`: start the application's nodes as supervised processes, print where to look, stop on Ctrl-C."""
from __future__ import annotations

import argparse
import logging
import time
import uuid
from collections.abc import Callable
from pathlib import Path

from teleop_app.commands.node import add_camera_arguments, add_topology_arguments, camera_overrides, topology_from_args
from teleop_app.glove_sources import GLOVE_SOURCES

log = logging.getLogger(__name__)

# `make run` starts in this task, so the hand holds the object from the first second and the synthetic operator
# (script "task") manipulates it. Task and object names are those of teleop_app.tasks.catalog.TASKS and
# controller.world.OBJECTS, written out so `dexgen --help` imports neither (a test keeps them in step).
DEFAULT_TASK = "reorient_large_up"
OBJECT_NAMES = ("cube_large", "cube_small", "ball", "cylinder", "long_box", "pen", "screwdriver", "syringe",
                "cube_medium", "capsule", "box_flat")  # controller.world.OBJECTS, in its order
TASK_NAMES = ("free", "reorient_large_up", "reorient_small_up", "reorient_large_down", "reorient_small_down",
              "func_grasp", "func_grasp_horizontal", "func_grasp_pen", "regrasp_ball", "regrasp_cylinder",
              "reorient_medium_up", "reorient_medium_down", "regrasp_capsule", "reorient_box_flat_up")
# --input replay of a scene recording: its task start is sent once the robot (and the console) are heard, or after
# this long anyway (a node's start imports MuJoCo or the web server: seconds on a busy machine).
RIG_UP_S = 30.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = ("Start the application's nodes as supervised processes: robot (MuJoCo sim), input (synthetic "
                     "or replayed glove), retargeter, guidance (DexGen), console (the web page; not with --headless) "
                     "and, with --record, the recorder. The console's address is logged once it is listening.")
    add_topology_arguments(p)
    p.add_argument("--input", choices=(*GLOVE_SOURCES, "scripted"), default="synthetic",
                   help="glove input: " + "; ".join(f"{n}: {k.summary}" for n, k in GLOVE_SOURCES.items())
                        + "; scripted: the scripted joint-target driver (no retargeting)")
    p.add_argument("input_file", nargs="?", default="", help="recording to replay (with --input replay)")
    add_camera_arguments(p)
    p.add_argument("--script", default="task",
                   help="synthetic operator script: 'task' (operates on the robot's task: start grasp -> target "
                        "grasp and back), 'demo', a sample or a gesture name")
    p.add_argument("--task", default=DEFAULT_TASK, choices=TASK_NAMES, metavar="TASK",
                   help="operator task the robot starts in (its object in the hand in a cached grasp); 'free' = "
                        "--object on the table or palm. Tasks: " + ", ".join(TASK_NAMES))
    p.add_argument("--speed", type=float, default=1.0, help="replay speed")
    p.add_argument("--object", default="cube_large", choices=OBJECT_NAMES, metavar="OBJECT",
                   help="object (with --task free; a task brings its own): " + ", ".join(OBJECT_NAMES))
    p.add_argument("--no-arm", action="store_true", help="a mocap wrist instead of the Panda arm")
    p.add_argument("--record", default="", metavar="FILE", help="also record every bus topic to FILE")
    p.add_argument("--headless", action="store_true", help="no web console")
    p.add_argument("--checkpoint", default="", help="DexGen checkpoint folder (default: the shipped one)")
    p.add_argument("--no-guidance", action="store_true", help="don't start the DexGen guidance service")
    p.add_argument("--set", action="append", default=[], metavar="guidance.KEY=VALUE",
                   help="the controller's settings (controller.model.GuidanceSettings), as in `dexgen node guidance` "
                        "and every evaluation, e.g. guidance.command_filter=0.5 guidance.command_motion=fk "
                        "guidance.command_squeeze=0")
    p.add_argument("--port", type=int, default=8080, help="web console port (served on 127.0.0.1)")
    p.add_argument("--on-disconnect", choices=("continue", "hold"), default="continue",
                   help="when the last browser tab closes: change nothing, or e-stop (hold hand and arm)")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0 = until Ctrl-C)")


def build_nodes(args: argparse.Namespace) -> list:
    # deferred: `dexgen --help` builds every subcommand's parser without loading its engine
    from teleop_app.launcher import NodeSpec

    arm = not args.no_arm
    task = getattr(args, "task", "free")
    # Recordings travel as names inside the recordings folder: the nodes may not share our working directory, and
    # `recordings/X.dgrec` typed at the repository root means recordings/X.dgrec (issue 25.7).
    args.input_file = _recording_name(args.input_file, must_exist=True) if args.input == "replay" else args.input_file
    args.record = _recording_name(args.record, must_exist=False)
    robot = [f"world.object_name={args.object}", f"world.with_arm={arm}", f"task={task}"]
    if args.headless:  # no console to send app/config: the robot runs on its own defaults instead of holding
        robot.append("require_config=false")
    nodes = [NodeSpec("robot", robot)]
    if args.input == "scripted":
        nodes.append(NodeSpec("driver"))
    else:
        if args.input == "synthetic":
            nodes.append(NodeSpec("input", ["source=synthetic", f"script={args.script}"]))
        elif args.input == "replay":
            if not args.input_file:
                raise SystemExit("dexgen run --input replay needs a recording file (see recordings/)")
            nodes.append(NodeSpec("input", ["source=replay", f"recording={args.input_file}",
                                            f"speed={args.speed}", "loop=true"]))
        elif args.input == "camera":
            if args.video is not None:  # the node may not share our working directory
                args.video = str(Path(args.video).resolve())
            nodes.append(NodeSpec("input", ["source=camera", "camera.loop=true", *camera_overrides(args)]))
        # live: the glove program publishes glove/frame itself (teleop_app/glove/example_client.py).
        nodes.append(NodeSpec("retargeter", [f"with_arm={arm}"]))
        if not args.no_guidance:  # without a checkpoint it stays up and says so; assist then holds the hand
            checkpoint = [f"guidance.checkpoint={args.checkpoint}"] if args.checkpoint else []
            nodes.append(NodeSpec("guidance", [*checkpoint, *args.set]))
    if args.record:
        # A crashed recorder is restarted onto the same file: it continues this session's recording (append), by a
        # standby process that is ready, so the recording's hole is the restart's fraction of a second.
        session = uuid.uuid4().hex[:12]
        nodes.append(NodeSpec("recorder", [f"out={args.record}", f"session={session}"],
                              restart_overrides=["append=true"], standby=True))
    if not args.headless:
        # The console's first app_config must name the same input, or the input node switches to what it names.
        source = []
        if args.input == "camera":
            source = ["settings.input_source=camera", f"settings.camera_video={args.video or ''}",
                      f"settings.camera_device={args.device or 0}", f"settings.camera_mirror={bool(args.mirror)}"]
        elif args.input == "replay":
            source = ["settings.input_source=replay", f"settings.recording={args.input_file}",
                      f"settings.replay_speed={args.speed}", "settings.replay_loop=true"]
        nodes.append(NodeSpec("console", [f"port={args.port}", f"with_arm={arm}", f"object_name={args.object}",
                                          f"on_disconnect={args.on_disconnect}",
                                          f"settings.object_name={args.object}", f"settings.task={task}",
                                          f"settings.gesture={args.script}", *source,
                                          *console_guidance_overrides(args.set)]))
    return nodes


# The guidance settings the console sends in app_config (over the guidance node's own): `dexgen run --set` gives
# them to the console too, or its first app_config would put the console's defaults back in force.
CONSOLE_GUIDANCE_KEYS = ("guidance_strength", "ddim_steps", "mode", "command_motion", "command_filter")


def guidance_overrides_problem(overrides: list[str], checkpoint: str) -> str:
    """Why `--set` (and --checkpoint) cannot configure the controller (checked before any node starts), or ""."""
    # deferred: they pull in mujoco, torch, tqdm, which importing this module does not need
    from controller.model.guidance import check_settings_and_checkpoint
    from teleop_app.nodes.guidance import GuidanceNodeConfig
    from teleop_app.overrides import apply_overrides

    bad = [o for o in overrides if not o.startswith("guidance.")]
    if bad:
        return f"--set {bad[0]}: `dexgen run --set` takes the controller's guidance.KEY=VALUE only"
    try:
        cfg = apply_overrides(GuidanceNodeConfig(), [*overrides, *([f"guidance.checkpoint={checkpoint}"]
                                                                    if checkpoint else [])])
        check_settings_and_checkpoint(cfg.guidance)
    except ValueError as exc:
        return str(exc)
    return ""


def console_guidance_overrides(overrides: list[str]) -> list[str]:
    """The console's `settings.KEY=VALUE` for the guidance overrides it sends in app_config."""
    out = []
    for item in overrides:
        key, _, value = item.partition("=")
        name = key.removeprefix("guidance.")
        if name in CONSOLE_GUIDANCE_KEYS:
            out.append(f"settings.{name}={value}")
    return out


def _recording_name(path: str, must_exist: bool) -> str:
    # deferred: `dexgen --help` builds every subcommand's parser without loading its engine
    from teleop_app.recording.paths import UnsafePathError, recording_name

    if not path:
        return path
    try:
        return recording_name(path, must_exist=must_exist)
    except (UnsafePathError, FileNotFoundError):
        return path  # left as given: the node (or record_path_problem) says what is wrong with it


def record_path_problem(path: str) -> str:
    """Why the recorder could not write `path` (checked before any node starts), or "" when it can."""
    import os
    from pathlib import Path

    # deferred: `dexgen --help` builds every subcommand's parser without loading its engine
    from teleop_app.recording import resolve_recording_path
    from teleop_app.recording.paths import DEFAULT_RECORDINGS_ROOT, UnsafePathError

    try:
        resolved = resolve_recording_path(path, None, must_exist=False)
    except UnsafePathError:
        return (f"recordings are written inside {DEFAULT_RECORDINGS_ROOT} (a path relative to it, e.g. "
                f"--record {Path(path).name})")
    if resolved.exists():
        return f"{resolved} already exists (the recorder never overwrites a recording)"
    parent = next((p for p in (resolved.parent, *resolved.parent.parents) if p.exists()), None)
    if parent is None or not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        return f"cannot create {resolved} ({parent} is not a writable folder)"
    return ""


def main(args: argparse.Namespace) -> int:
    # deferred: `dexgen --help` builds every subcommand's parser without loading its engine
    from teleop_app.bus import Bus
    from teleop_app.commands.launch import launch
    from teleop_app.commands.recorded_scene import RecordedScene, recorded_scene_start

    if args.record:
        problem = record_path_problem(args.record)
        if problem:
            log.error("run: --record %s: %s; nothing started", args.record, problem)
            return 2
    problem = "" if args.no_guidance else guidance_overrides_problem(args.set, args.checkpoint)
    if problem:
        log.error("run: %s; nothing started", problem)
        return 2
    topo = topology_from_args(args)
    nodes = build_nodes(args)
    start = recorded_scene_start(args.input_file, None) if args.input == "replay" else {}
    if not start:
        return launch(nodes, topo, args.duration)
    # It sends the recording's settings (app/config) in the console's stead, so it joins with the console's role.
    with Bus(topo.bus_joining("console"), node="run-replay") as bus:
        scene = RecordedScene(bus, args.input_file, start, speed=args.speed, loop=True)
        return launch(nodes, topo, args.duration, on_tick=send_when_up(scene, console=not args.headless))


def send_when_up(scene, console: bool, give_up_s: float = RIG_UP_S) -> Callable[[], None]:
    """A launcher tick that sends the scene recording's app_config once: when the robot is heard and, with a
    console, the console's app_config too (the console then adopts ours instead of sending its own over it), or
    after give_up_s with what was heard."""
    deadline = time.monotonic() + give_up_s
    sent = False

    def tick() -> None:
        nonlocal sent
        if sent or (not scene.heard(console) and time.monotonic() < deadline):
            return
        sent = True
        scene.send()

    return tick

