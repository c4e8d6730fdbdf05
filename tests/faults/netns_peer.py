"""A bus peer for tests/faults/test_bus_identity_netns.py, run inside a network namespace (`ip netns exec NS python
netns_peer.py MODE CONFIG_JSON`); prints one JSON line with what it saw.

MODE stranger: for 3 s put valid teleop commands and glove frames raw (past our Publisher's role check).
MODE wait: wait (60 s at most) until the robot's and the retargeter's heartbeats are heard.
MODE chain: in the input slot, read the robot's and the retargeter's heartbeats (what they received so far), then
publish glove frames until robot/state says the hand follows teleop.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from teleop_app.bus import Bus, BusConfig, encode, keys  # noqa: E402
from teleop_app.bus.examples import example  # noqa: E402
from teleop_app.glove.scripts import named_script  # noqa: E402
from teleop_app.glove.synthetic import SyntheticSource  # noqa: E402


def stranger(bus: Bus) -> dict[str, Any]:
    cmd, glove = bus.publisher(keys.TELEOP_COMMAND), bus.publisher(keys.GLOVE_FRAME)
    source = SyntheticSource(named_script("power_grasp"))
    matched, seq = False, 10**6
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        seq += 1
        cmd.put_raw(encode(example("teleop_command", seq=seq, t_s=time.time())))
        glove.put_raw(encode(source.sample(0.5, seq=seq, t_s=time.time()).to_message()))
        matched = matched or cmd.matched or glove.matched
        time.sleep(0.01)
    return {"matched": matched, "peers": len(bus.session.info.peers_zid())}


def wait(bus: Bus, timeout_s: float = 60.0) -> dict[str, Any]:
    beats = {n: bus.latest(keys.health(n)) for n in ("robot", "retargeter")}
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not all(b.get(max_age_s=0.5) for b in beats.values()):
        time.sleep(0.05)
    return {"heard": sorted(n for n, b in beats.items() if b.get(max_age_s=0.5))}


def chain(bus: Bus, timeout_s: float = 60.0) -> dict[str, Any]:
    beats = {n: bus.latest(keys.health(n)) for n in ("robot", "retargeter")}
    state = bus.latest(keys.ROBOT_STATE)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not all(b.get(max_age_s=0.5) for b in beats.values()):
        time.sleep(0.05)
    before = {n: (b.get() or {}).get("counters") for n, b in beats.items()}
    pub = bus.publisher(keys.GLOVE_FRAME)
    source = SyntheticSource(named_script("power_grasp"))
    t0, seq, following = time.monotonic(), 0, False
    while time.monotonic() < deadline and not following:
        seq += 1
        pub.put(source.sample(time.monotonic() - t0, seq=seq, t_s=time.time()).to_message())
        m = state.get(max_age_s=0.5)
        following = m is not None and m["command_source"] == "teleop"
        time.sleep(0.02)
    return {"before": before, "following": following, "frames": seq}


def main() -> int:
    mode, cfg = sys.argv[1], BusConfig.from_dict(json.loads(sys.argv[2]))
    with Bus(cfg, node=f"netns-{mode}") as bus:
        out = {"stranger": stranger, "wait": wait, "chain": chain}[mode](bus)
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
