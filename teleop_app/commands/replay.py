"""`dexgen replay FILE`: publish a recording's glove frames on the bus in real time (the rig's input node)."""
from __future__ import annotations

import argparse
import contextlib
import logging
import signal
import sys
import threading

from teleop_app.commands.node import add_topology_arguments, open_tool_bus, topology_from_args

log = logging.getLogger("dexgen.replay")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", metavar="FILE", help="recording to play (relative paths are inside --root)")
    parser.add_argument("--speed", type=float, default=1.0, metavar="X", help="playback rate (2 = twice as fast)")
    parser.add_argument("--loop", action="store_true", help="start over after the last frame (until Ctrl-C)")
    parser.add_argument("--start", type=float, default=0.0, metavar="S", help="start S seconds into the recording")
    parser.add_argument("--duration", type=float, default=0.0, metavar="S", help="stop after S seconds (0 = at the end)")
    parser.add_argument("--wait", type=float, default=2.0, metavar="S",
                        help="wait up to S seconds for a subscriber before the first frame")
    parser.add_argument("--root", default=None, metavar="DIR", help="folder recordings must stay in (default: recordings/)")
    add_topology_arguments(parser)
    parser.add_argument("--join", action="store_true",
                        help="join a running rig as a tool (ephemeral port) instead of taking its `input` slot: with "
                             "an input node up, the frames go on glove/live, which it relays while the console's "
                             "input source is live (refused, saying so, otherwise)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override an InputNodeConfig field, e.g. --set heartbeat_hz=0")


def main(args: argparse.Namespace) -> int:
    # deferred: they pull in mujoco, which importing this module does not need
    from teleop_app.nodes.input import InputNode, InputNodeConfig
    from teleop_app.nodes.lifecycle import stop_on_signals
    from teleop_app.overrides import apply_overrides
    from teleop_app.recording import RecordingFormatError, UnsafePathError, resolve_recording_path

    try:
        cfg = apply_overrides(InputNodeConfig(
            source="replay", recording=args.file, root=args.root or "", speed=args.speed, loop=args.loop,
            start_s=args.start, duration_s=args.duration, wait_subscriber_s=args.wait,
        ), args.set)
        resolve_recording_path(cfg.recording, cfg.root or None)  # refuse a bad path before the bus is up
        topology = topology_from_args(args)
    except (UnsafePathError, FileNotFoundError, ValueError) as exc:
        log.error("%s", exc)
        return 2
    bus = open_tool_bus(topology, "input", args.join, "plays alongside it", join_role="device")
    if bus is None:
        return 2
    with bus, contextlib.ExitStack() as stack:
        if args.join:
            refusal = _join_plan(bus, cfg)
            if refusal:
                log.error("%s; nothing published", refusal)
                return 1
        # before the node listens to app_config (see there); a scene bus of its own stays open for the replay
        scene = _start_recorded_scene(bus, cfg, args.join, topology, stack)
        try:
            node = InputNode(cfg, bus)
        except (RecordingFormatError, UnsafePathError, FileNotFoundError, ValueError) as exc:
            log.error("%s", exc)
            return 2
        # Ctrl-C ends the replay cleanly, with its summary; the caller's handlers come back afterwards.
        previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
        stop_on_signals(node.stop)
        try:
            stats = node.run()
        finally:
            node.close()
            if threading.current_thread() is threading.main_thread():
                for sig, handler in previous.items():
                    signal.signal(sig, handler)
    log.info("%s: %d frames published in %.2f s (%.1f Hz, speed %g)%s%s", args.file, stats.published,
             stats.duration_s, stats.rate_hz, cfg.speed, f"; scene: {scene}" if scene else "",
             f"; recording damaged: {'; '.join(stats.recording_issues)}" if stats.recording_issues else "")
    return 0


def _start_recorded_scene(bus, cfg, join: bool, topology=None, stack=None, listen_s: float = 1.5) -> str:
    """A scene recording (its header carries a task start): its app_config sent as the console's recording picker
    sends it (RecordedScene), after listening up to listen_s for the robot and the app_config in force. Returns what
    was started ("" for none); an unusable start is warned about and the file plays without it.

    Sent before the node subscribes to app_config: its own message is not a console taking charge of it (with
    one, the end of the replay would no longer end the command). On a secured rig only a console may put
    app/config, so the settings go out on a bus of the console's role, opened for them (closed with `stack`)."""
    # deferred: `dexgen --help` builds every subcommand's parser without loading its engine
    from teleop_app.bus import Bus
    from teleop_app.commands.recorded_scene import RecordedScene, recorded_scene_start

    start = recorded_scene_start(cfg.recording, cfg.root or None)
    if not start:
        return ""
    if topology is not None and topology.secure and stack is not None:
        bus = stack.enter_context(Bus(topology.bus_joining("console"), node="replay-scene"))
    scene = RecordedScene(bus, cfg.recording, start, speed=cfg.speed, loop=cfg.loop, join=join)
    scene.wait(listen_s)
    return scene.send()


def _join_plan(bus, cfg, listen_s: float = 1.5) -> str:
    """How a joining replay reaches the robot, set in cfg; the reason it would not, or "".

    A rig without an input node takes the frames on glove/frame. One with an input node drops them there (its own
    stream's seq is ahead: `stale.seq`), so they go on glove/live, relayed by it while the console's source is live.
    """
    import time

    # deferred: `dexgen --help` builds every subcommand's parser without loading its engine
    from teleop_app.bus import keys

    cfg.follow_config = False  # a tool plays its file; the console drives the rig's input node, not this one
    input_hb = bus.latest(keys.health("input"))
    config = bus.latest(keys.APP_CONFIG, restart_after_s=float("inf"))
    deadline = time.monotonic() + listen_s
    while time.monotonic() < deadline and (input_hb.get() is None or config.get() is None):
        time.sleep(0.05)
    hb, app = input_hb.get(), config.get()
    if hb is None:
        log.info("replay: no input node on the rig: publishing on %s", keys.GLOVE_FRAME)
        return ""
    source = app.get("input_source") if app is not None else None
    if source != "live":
        return (f"the rig's input node is playing its own input ({source or hb.get('status')}) and would drop these "
                f"frames: choose input 'live' in the console, then run this again (the input node relays "
                f"{keys.GLOVE_LIVE} while live)")
    cfg.publish_topic = keys.GLOVE_LIVE
    log.info("replay: the console's input is live: publishing on %s, relayed by the input node", keys.GLOVE_LIVE)
    return ""


if __name__ == "__main__":  # `python -m teleop_app.commands.replay`: the same command without the whole CLI
    from teleop_app.cli import run_standalone

    sys.exit(run_standalone("replay", __doc__, add_arguments, main))
