"""`dexgen run`: start the application's nodes as supervised processes, print where to look, stop on Ctrl-C."""
from __future__ import annotations

import argparse
import logging
from pathlib import Path

from teleop_app.commands.node import add_camera_arguments, add_topology_arguments, camera_overrides, topology_from_args

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_topology_arguments(p)
    p.add_argument("--input", choices=("synthetic", "replay", "camera", "live", "scripted"), default="synthetic",
                   help="glove input: a synthetic operator, a recording, hand tracking on a camera or video, "
                        "an external live publisher, or the scripted joint-target driver (no retargeting)")
    p.add_argument("input_file", nargs="?", default="", help="recording to replay (with --input replay)")
    add_camera_arguments(p)
    p.add_argument("--script", default="demo", help="synthetic operator script (gesture or sample name)")
    p.add_argument("--speed", type=float, default=1.0, help="replay speed")
    p.add_argument("--object", default="cube_large", help="object name (see controller.world.OBJECTS)")
    p.add_argument("--no-arm", action="store_true", help="a mocap wrist instead of the Panda arm")
    p.add_argument("--record", default="", metavar="FILE", help="also record every bus topic to FILE")
    p.add_argument("--headless", action="store_true", help="no web console")
    p.add_argument("--checkpoint", default="", help="DexGen checkpoint folder (default: the shipped one)")
    p.add_argument("--no-guidance", action="store_true", help="don't start the DexGen guidance service")
    p.add_argument("--port", type=int, default=8080, help="web console port (served on 127.0.0.1)")
    p.add_argument("--on-disconnect", choices=("continue", "hold"), default="continue",
                   help="when the last browser tab closes: change nothing, or e-stop (hold hand and arm)")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0 = until Ctrl-C)")


def build_nodes(args: argparse.Namespace) -> list:
    from teleop_app.launcher import NodeSpec

    arm = not args.no_arm
    nodes = [NodeSpec("robot", [f"world.object_name={args.object}", f"world.with_arm={arm}"])]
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
            nodes.append(NodeSpec("guidance", [f"checkpoint={args.checkpoint}"] if args.checkpoint else []))
    if args.record:
        nodes.append(NodeSpec("recorder", [f"out={args.record}"]))
    if not args.headless:
        camera = []
        if args.input == "camera":  # the console's first app_config must name the same camera
            camera = ["settings.input_source=camera", f"settings.camera_video={args.video or ''}",
                      f"settings.camera_device={args.device or 0}", f"settings.camera_mirror={bool(args.mirror)}"]
        nodes.append(NodeSpec("console", [f"port={args.port}", f"with_arm={arm}", f"object_name={args.object}",
                                          f"on_disconnect={args.on_disconnect}",
                                          f"settings.object_name={args.object}", *camera]))
    return nodes


def main(args: argparse.Namespace) -> int:
    from teleop_app.commands.sim import StateMonitor
    from teleop_app.launcher import Launcher, LaunchConfig
    from teleop_app.nodes.lifecycle import stop_on_signals

    if not args.headless:
        # The console node logs the address it actually bound (the next free port if this one is taken).
        log.info("run: web console at http://127.0.0.1:%d", args.port)
    topo = topology_from_args(args)
    launcher = Launcher(LaunchConfig(nodes=build_nodes(args), topology=topo,
                                     log_level=logging.getLevelName(logging.getLogger().level)))
    stop_on_signals(launcher.stop)
    monitor = StateMonitor(topo)
    try:
        launcher.run(args.duration, on_tick=monitor.report)
    finally:
        monitor.close()
    return 0
