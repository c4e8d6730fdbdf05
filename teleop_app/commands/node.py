"""`dexgen node NAME`: start one node alone, with endpoints that may point at other machines."""
from __future__ import annotations

import argparse
import logging

from teleop_app.glove_sources import played_sources
from teleop_app.topology import NODE_TABLE, TopologyConfig, parse_hosts

log = logging.getLogger(__name__)

NODES = ("robot", "input", "retargeter", "guidance", "recorder", "console", "driver")


def add_topology_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rig", default="default", help="rig name (key-expression prefix dexgen/<rig>/)")
    p.add_argument("--base-port", type=int, default=None, help="first port of the node table (default 7450)")
    p.add_argument("--host", action="append", metavar="NODE=IP",
                   help=f"a node that runs on another machine (nodes: {', '.join(NODE_TABLE)}); repeatable")
    p.add_argument("--credentials", default=None, metavar="DIR",
                   help="where the rig's bus credentials live (default ~/.config/dexgen; made on first use)")
    p.add_argument("--insecure", action="store_true",
                   help="no bus identity: no Zenoh authentication, no access control (any local peer may publish)")
    p.add_argument("--no-tls", action="store_true",
                   help="bus identity by user-password only, over plain TCP (no certificates, no encryption)")


def topology_from_args(args: argparse.Namespace) -> TopologyConfig:
    topo = TopologyConfig(rig=args.rig, hosts=parse_hosts(args.host), secure=not getattr(args, "insecure", False),
                          credentials_home=getattr(args, "credentials", None), tls=not getattr(args, "no_tls", False))
    if args.base_port is not None:
        topo.base_port = args.base_port
    return topo


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = ("Start one node of the rig's table. On the bus it authenticates as its role (Zenoh user-password "
                     "and TLS certificate from ~/.config/dexgen/<rig>/, made on first use; --credentials DIR "
                     "elsewhere) and Zenoh refuses any peer without the rig's credentials, and any put on a key its "
                     "sender's role does not own. Every machine of a --host rig needs the same credentials folder; "
                     "a program outside the table gets one role's files from `dexgen credentials --export ROLE`.")
    p.add_argument("name", choices=NODES, help="which node")
    p.add_argument("--input", choices=played_sources(), default=None,
                   help="input node: its source (the same as --set source=...)")
    add_topology_arguments(p)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a field of the node's config (e.g. world.object_name=ball, speed=0)")
    add_camera_arguments(p)
    p.add_argument("--standby", action="store_true",
                   help="import and configure the node, then wait for a line on stdin before joining the bus (the "
                        "Launcher's spare, so a restart is immediate); end of input exits")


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
    run_node(args.name, topology_from_args(args), overrides, standby=getattr(args, "standby", False))
    return 0


def run_node(name: str, topo: TopologyConfig, overrides: list[str], standby: bool = False) -> None:
    """Build node `name` from its default config plus overrides and run it until stopped. With `standby` it waits,
    imported and configured, for a line on stdin first (nothing on the bus yet: the live node holds its port)."""
    import signal
    import sys

    # deferred: `dexgen --help` builds every subcommand's parser without loading its engine
    from teleop_app import profiling
    from teleop_app.bus import Bus, zenoh_refusals
    from teleop_app.nodes.lifecycle import NODE_SWITCH_INTERVAL_S, end_with_supervisor
    from teleop_app.overrides import apply_overrides
    from teleop_app.topology import NODE_SERVERS, load_symbol

    if name not in NODE_SERVERS:  # argparse choices keep us from here
        raise ValueError(f"unknown node {name!r}; known: {sorted(NODE_SERVERS)}")
    end_with_supervisor()  # a launcher's node in a session of its own: it still ends with the launcher
    config_cls, serve = (load_symbol(spec) for spec in NODE_SERVERS[name])
    cfg = apply_overrides(config_cls(), overrides)
    if standby:
        # Ctrl-C reaches the whole process group: the launcher ends a spare by closing its input instead.
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
        if not sys.stdin.readline():  # end of input: the launcher no longer needs this spare
            return
        signal.signal(signal.SIGINT, previous)
        log.info("node %s: standby taking over", name)
    sys.setswitchinterval(NODE_SWITCH_INTERVAL_S)
    if topo.secure:  # count what this node's Zenoh refuses (zenoh-python has no counter of it): in the heartbeat
        zenoh_refusals.watch()
    try:
        with Bus(topo.bus_for(name), node=name) as bus:
            profiling.wrap(serve)(cfg, bus)
    finally:
        profiling.dump_if_active(name)


def open_tool_bus(topo: TopologyConfig, node: str, join: bool, joined_hint: str, join_role: str = "monitor"):
    """The bus of a CLI tool that takes a node's slot (`dexgen record`: the recorder's, `dexgen replay`: the
    input's) or, with --join, joins the rig beside it as `join_role`. None (logged, saying why) when the slot is
    taken."""
    import zenoh

    # deferred: `dexgen --help` builds every subcommand's parser without loading its engine
    from teleop_app.bus import Bus

    try:
        return Bus(topo.bus_joining(join_role) if join else topo.bus_for(node), node=node)
    except zenoh.ZError as exc:
        log.error("cannot open the bus (%s); is a%s %s node already running? --join %s",
                  str(exc).split(" at /")[0], "n" if node[0] in "aeiou" else "", node, joined_hint)
        return None
