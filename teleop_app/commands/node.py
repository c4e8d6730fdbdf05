"""`dexgen node NAME`: start one node alone, with endpoints that may point at other machines."""
from __future__ import annotations

import argparse
import logging

from teleop_app.topology import NODE_TABLE, TopologyConfig, parse_hosts

log = logging.getLogger(__name__)

NODES = ("robot", "input", "retargeter", "guidance", "recorder", "console", "driver")


def add_topology_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rig", default="default", help="rig name (key-expression prefix dexgen/<rig>/)")
    p.add_argument("--base-port", type=int, default=None, help="first port of the node table (default 7450)")
    p.add_argument("--host", action="append", metavar="NODE=IP",
                   help=f"a node that runs on another machine (nodes: {', '.join(NODE_TABLE)}); repeatable")


def topology_from_args(args: argparse.Namespace) -> TopologyConfig:
    topo = TopologyConfig(rig=args.rig, hosts=parse_hosts(args.host))
    if args.base_port is not None:
        topo.base_port = args.base_port
    return topo


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", choices=NODES, help="which node")
    p.add_argument("--input", choices=("synthetic", "replay", "camera"), default=None,
                   help="input node: its source (the same as --set source=...)")
    add_topology_arguments(p)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a field of the node's config (e.g. world.object_name=ball, speed=0)")
    add_camera_arguments(p)


def add_camera_arguments(p: argparse.ArgumentParser) -> None:
    """--input camera with --device N | --video FILE and --mirror (for `dexgen run` and `dexgen node input`)."""
    p.add_argument("--device", type=int, default=None, help="camera input: camera index (default 0)")
    p.add_argument("--video", default=None, metavar="FILE", help="camera input: track a video file instead")
    p.add_argument("--mirror", action="store_true", help="camera input: drive the right robot hand with a left hand")


def camera_overrides(args: argparse.Namespace) -> list[str]:
    """The input node's overrides for --device / --video / --mirror (both at once is refused)."""
    if args.device is not None and args.video is not None:
        raise SystemExit("camera input: give --device N or --video FILE, not both")
    out = []
    if args.video is not None:
        out.append(f"camera.video={args.video}")
    if args.device is not None:
        out.append(f"camera.device={args.device}")
    if args.mirror:
        out.append("camera.mirror=true")
    return out


def main(args: argparse.Namespace) -> int:
    overrides = list(args.set)
    if args.name == "input" and getattr(args, "input", None):
        overrides = [f"source={args.input}", *camera_overrides(args), *overrides]
    elif args.device is not None or args.video is not None or args.mirror or getattr(args, "input", None):
        raise SystemExit("--input, --device, --video and --mirror are options of `dexgen node input`")
    run_node(args.name, topology_from_args(args), overrides)
    return 0


def run_node(name: str, topo: TopologyConfig, overrides: list[str]) -> None:
    """Build node `name` from its default config plus overrides and run it until stopped."""
    from teleop_app.bus import Bus
    from teleop_app.overrides import apply_overrides

    with Bus(topo.bus_for(name), node=name) as bus:
        if name == "robot":
            from teleop_app.nodes.robot import RobotNodeConfig, serve

            serve(apply_overrides(RobotNodeConfig(), overrides), bus)
        elif name == "input":
            from teleop_app.nodes.input import InputNodeConfig
            from teleop_app.nodes.input import serve as serve_input

            serve_input(apply_overrides(InputNodeConfig(), overrides), bus)
        elif name == "retargeter":
            from teleop_app.nodes.retargeter import RetargeterNodeConfig
            from teleop_app.nodes.retargeter import serve as serve_retargeter

            serve_retargeter(apply_overrides(RetargeterNodeConfig(), overrides), bus)
        elif name == "guidance":
            from teleop_app.nodes.guidance import GuidanceNodeConfig
            from teleop_app.nodes.guidance import serve as serve_guidance

            serve_guidance(apply_overrides(GuidanceNodeConfig(), overrides), bus)
        elif name == "recorder":
            from teleop_app.nodes.recorder import RecorderNodeConfig
            from teleop_app.nodes.recorder import serve as serve_recorder

            serve_recorder(apply_overrides(RecorderNodeConfig(), overrides), bus)
        elif name == "console":
            from teleop_app.nodes.console import ConsoleNodeConfig
            from teleop_app.nodes.console import serve as serve_console

            serve_console(apply_overrides(ConsoleNodeConfig(), overrides), bus)
        elif name == "driver":
            from teleop_app.nodes.lifecycle import stop_on_signals
            from teleop_app.nodes.scripted_driver import ScriptedDriver, ScriptedDriverConfig

            driver = ScriptedDriver(apply_overrides(ScriptedDriverConfig(), overrides), bus)
            stop_on_signals(driver.stop)
            driver.run()
        else:  # argparse choices keep us from here
            raise ValueError(f"unknown node {name!r}")
