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
"""
from __future__ import annotations

import argparse
import logging
import sys
import time

from teleop_app.glove.frame import GLOVE_TOPIC, GloveFrame
from teleop_app.glove.synthetic import GloveScript, SyntheticGloveConfig, SyntheticSource

log = logging.getLogger("glove.example_client")


def make_device(rate_hz: float) -> SyntheticSource:
    """The stand-in device; a real driver opens its SDK / socket here."""
    script = GloveScript((("open", 2.0), ("precision_pinch", 3.0), ("power_grasp", 3.0), ("release", 1.0)),
                         wrist_motion="turning", loop=True)
    return SyntheticSource(script, SyntheticGloveConfig(rate_hz=rate_hz, source="example-client"))


def read_device(device: SyntheticSource, now_s: float) -> GloveFrame | None:
    """One reading from the device as a GloveFrame, or None if it has nothing new (a real SDK call goes here)."""
    return device.next_frame(now_s)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rate-hz", type=float, default=60.0)
    parser.add_argument("--seconds", type=float, default=10.0, help="how long to publish (0 = until Ctrl-C)")
    parser.add_argument("--dry-run", action="store_true", help="do not open the bus; log the frames instead")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")

    publish = None
    if not args.dry_run:
        # ---- PLUG-IN POINT: the bus. Imported here so the example (and the glove package) need no bus to load.
        # Assumed API of teleop_app.bus (provided by the bus engineer): a config, a session, a publisher on a
        # topic suffix, and one codec that turns the message dict into bytes.
        from teleop_app.bus.config import BusConfig, open_session  # noqa: PLC0415

        session = open_session(BusConfig())
        publisher = session.publisher(GLOVE_TOPIC)
        publish = publisher.put  # put(message_dict): encodes with the bus codec and sends
        # ---- end of plug-in point

    device = make_device(args.rate_hz)
    period = 1.0 / args.rate_hz
    start = time.monotonic()
    sent = 0
    try:
        while args.seconds <= 0 or time.monotonic() - start < args.seconds:
            now = time.monotonic()
            frame = read_device(device, now)
            if frame is not None:
                if publish is not None:
                    publish(frame.to_message())
                elif sent % int(args.rate_hz) == 0:
                    log.info("frame seq=%d index tip (wrist frame) = %s m", frame.seq, frame.keypoints[8].round(3))
                sent += 1
            time.sleep(max(0.0, period - (time.monotonic() - now)))
    except KeyboardInterrupt:
        pass
    finally:
        device.close()
        if publish is not None:
            session.close()
    log.info("published %d glove frames", sent)
    return 0


if __name__ == "__main__":
    sys.exit(main())
