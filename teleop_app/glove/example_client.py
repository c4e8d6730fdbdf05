"""Example: how an external program (a real glove, a VR headset, a camera hand tracker) publishes glove frames.

Run it as `python -m teleop_app.glove.example_client --seconds 10`. It stands in for a device with the
synthetic adapter; a real driver replaces `read_device()` and keeps the rest:

1. Measure 21 hand keypoints in MANO/MediaPipe order and express them in the *wrist frame* of
   `recordings/FORMAT.md` (origin at the wrist, +z toward the middle fingertip, +y toward the thumb,
   +x out of the palm), in metres. Trackers that give world/camera keypoints: subtract the wrist and
   rotate by the inverse wrist orientation.
2. Give the wrist pose in the world frame (position m, orientation as a w-x-y-z quaternion).
3. Stamp each frame with its capture time `t_s` and a `seq` that increases by one per captured frame
   (gaps tell the receiver about drops), and name the device in `source`.
4. Publish `GloveFrame(...).to_message()` on the `glove/frame` topic at the device rate (60–120 Hz).
   Nothing else is needed: the retargeter subscribes to that topic, whichever program publishes.

Where it publishes: with no input node on the rig it takes the rig's `input` slot of the node table
(`TopologyConfig(...).bus_for("input")`) and publishes on `glove/frame`: it *is* the input node. When the slot is
taken (`dexgen run` started an input node), it joins the rig instead (`bus_joining("device")`) and publishes on
`glove/live`; the input node relays those frames to `glove/frame` while the console's input source is "live",
so two hands never interleave. `--join` joins without trying the slot.

Credentials: a rig started by the CLI admits only peers with its credentials (Zenoh user-password + TLS, docs/bus.md
"Identity on the bus"). In the input slot this program is role `input` and needs the rig's folder
(~/.config/dexgen/<rig>/, or `--credentials DIR`); joined it is role `device` and needs only the files of
`dexgen credentials --rig RIG --export device --to DIR` (then `--credentials DIR`). As `device` it may put
glove/live, nothing that drives the robot. `--insecure` / `--no-tls` match a rig started with them.
"""
from __future__ import annotations

import argparse
import logging
import sys
import time

from teleop_app.bus import Bus, keys
from teleop_app.glove.frame import GloveFrame
from teleop_app.glove.scripts import DEMO
from teleop_app.glove.synthetic import SyntheticGloveConfig, SyntheticSource
from teleop_app.topology import TopologyConfig, parse_hosts

log = logging.getLogger("glove.example_client")


def make_device(rate_hz: float) -> SyntheticSource:
    """The stand-in device; a real driver opens its SDK / socket here."""
    return SyntheticSource(DEMO, SyntheticGloveConfig(rate_hz=rate_hz, source="example-client"))


def read_device(device: SyntheticSource, now_s: float) -> GloveFrame | None:
    """One reading from the device as a GloveFrame, or None if it has nothing new (a real SDK call goes here)."""
    return device.next_frame(now_s)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rate-hz", type=float, default=60.0)
    parser.add_argument("--seconds", type=float, default=10.0, help="how long to publish (0 = until Ctrl-C)")
    parser.add_argument("--dry-run", action="store_true", help="do not open the bus; log the frames instead")
    parser.add_argument("--rig", default="default", help="rig name (key prefix dexgen/<rig>/)")
    parser.add_argument("--base-port", type=int, default=None, help="first port of the rig's node table")
    parser.add_argument("--host", action="append", default=[], metavar="NODE=IP", help="a node on another machine")
    parser.add_argument("--credentials", default=None, metavar="DIR",
                        help="the rig's credentials folder (default ~/.config/dexgen): the input slot needs the rig's "
                             "dictionary there, --join only device.json")
    parser.add_argument("--insecure", action="store_true", help="a rig started with --insecure (no bus identity)")
    parser.add_argument("--no-tls", action="store_true", help="a rig started with --no-tls (user-password only)")
    parser.add_argument("--join", action="store_true",
                        help="join a running rig (publish on glove/live, relayed by its input node while the console "
                             "says live) without trying the input slot first")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")

    bus = publisher = None
    if not args.dry_run:
        # ---- PLUG-IN POINT: the bus. Imported here so the dry run needs no Zenoh session.

        # A secured rig (the default) admits only peers with its credentials: the input slot as role `input`,
        # a joiner as role `device`, which may put glove/live and nothing that drives the robot.
        topology = TopologyConfig(rig=args.rig, hosts=parse_hosts(args.host), secure=not args.insecure,
                                  credentials_home=args.credentials, tls=not args.no_tls)
        if args.base_port is not None:
            topology.base_port = args.base_port
        topic = keys.GLOVE_FRAME
        bus = None
        if not args.join:
            try:
                bus = Bus(topology.bus_for("input"), node="input")  # the input slot: this program is the rig's glove
            except Exception as exc:  # noqa: BLE001 - zenoh raises ZError; the slot's port is taken
                if "in use" not in str(exc).lower():
                    raise
                log.info("the rig's input slot is taken (an input node runs, e.g. `dexgen run`): joining the rig "
                         "and publishing on %s; choose input 'live' in the console to drive the robot", keys.GLOVE_LIVE)
        if bus is None:
            bus, topic = Bus(topology.bus_joining("device"), node="live-glove"), keys.GLOVE_LIVE
        publisher = bus.publisher(topic)
        bus.start_heartbeat(status=lambda: f"live on {topic}")
        # ---- end of plug-in point

    device = make_device(args.rate_hz)
    # Stamps are wall-clock (like every bus message) while the loop runs on the monotonic clock, which never jumps.
    wall_offset = time.time() - time.monotonic()
    period = 1.0 / args.rate_hz
    start = time.monotonic()
    sent = 0
    try:
        while args.seconds <= 0 or time.monotonic() - start < args.seconds:
            now = time.monotonic()
            frame = read_device(device, now)
            if frame is not None:
                frame.t_s += wall_offset
                if publisher is not None:
                    publisher.put(frame.to_message())  # validated against glove_frame v1, then sent
                elif sent % int(args.rate_hz) == 0:
                    log.info("frame seq=%d index tip (wrist frame) = %s m", frame.seq, frame.keypoints[8].round(3))
                sent += 1
            time.sleep(max(0.0, period - (time.monotonic() - now)))
    except KeyboardInterrupt:
        pass
    finally:
        device.close()
        if bus is not None:
            bus.close()
    log.info("%s %d glove frames", "logged" if args.dry_run else "published", sent)
    return 0


if __name__ == "__main__":
    sys.exit(main())
