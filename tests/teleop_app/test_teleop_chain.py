"""End to end over Zenoh: synthetic glove -> retargeter -> robot node, each its own process; the hand follows the glove."""
import threading
import time

import numpy as np

from teleop_app.bus import Bus, find_free_base_port, keys
from teleop_app.launcher import LaunchConfig, Launcher, NodeSpec
from teleop_app.topology import NODE_TABLE, TopologyConfig

FLEX_JOINTS = [j for f in range(3) for j in (4 * f + 1, 4 * f + 2, 4 * f + 3)]  # index/middle/ring flexion
RATE_HZ = 60.0  # the input node's default frame rate
DEMO_PERIOD_S = 9.0  # demo script: open 2 s, pinch 3 s, power grasp 3 s, release 1 s


def test_hand_closes_when_the_glove_closes():
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    launcher = Launcher(LaunchConfig(
        # No console here (as `dexgen run --headless`): the robot runs on its defaults instead of holding for a config.
        nodes=[NodeSpec("robot", ["world.with_arm=true", "require_config=false"]),
               NodeSpec("input", ["source=synthetic", "script=demo"]),
               NodeSpec("retargeter", ["with_arm=true"])],
        topology=topo, restart=False,
    ))
    bus = Bus(topo.bus_joining(), node="test")
    commands, states = [], []
    bus.subscribe(keys.TELEOP_COMMAND, lambda m: commands.append((time.monotonic(), m["glove_seq"], m["arm_q_target"])))
    bus.subscribe(keys.ROBOT_STATE, lambda m: states.append((time.monotonic(), m["hand_q"][FLEX_JOINTS].mean(),
                                                              m["command_source"], m["arm_q"])))
    runner = threading.Thread(target=launcher.run, kwargs={"duration_s": 16.0})
    runner.start()
    runner.join(60)
    bus.close()
    assert not runner.is_alive()
    assert len(commands) > 300, f"only {len(commands)} teleop commands arrived"
    # Script phase of each command from its glove frame number; the robot state nearest in time gets it.
    cmd_t = np.array([c[0] for c in commands])
    phase = (np.array([c[1] for c in commands]) / RATE_HZ) % DEMO_PERIOD_S
    st_t = np.array([s[0] for s in states])
    flex = np.array([s[1] for s in states])
    teleop = np.array([s[2] == "teleop" for s in states])
    idx = np.clip(np.searchsorted(cmd_t, st_t), 0, len(cmd_t) - 1)
    st_phase = phase[idx]
    opened = teleop & (st_phase > 1.2) & (st_phase < 2.0)
    closed = teleop & (st_phase > 6.5) & (st_phase < 8.0)
    assert opened.sum() > 10 and closed.sum() > 10
    assert flex[closed].mean() - flex[opened].mean() > 0.4, (flex[opened].mean(), flex[closed].mean())
    # The arm receives IK targets and follows them (the demo's wrist turns).
    arm_targets = np.array([c[2] for c in commands])
    assert np.ptp(arm_targets, axis=0).max() > 0.05
    assert np.ptp(np.array([s[3] for s in states]), axis=0).max() > 0.05
