"""A stranger's glove frames (issue 16, item 12): any local peer can publish on glove/frame; the retargeter follows
the configured glove (its source and publisher session) and counts the rest, so they never drive the hand."""
from __future__ import annotations

import time

from helpers import wait_for
from teleop_app.bus import Bus, find_free_base_port, keys
from teleop_app.glove.scripts import named_script
from teleop_app.glove.synthetic import SyntheticSource
from teleop_app.nodes.retargeter import RetargeterNode, RetargeterNodeConfig
from teleop_app.topology import NODE_TABLE, TopologyConfig


def _rejected(node, reason):
    return node.bus.counters().get(keys.GLOVE_FRAME, {}).get("rejected", {}).get(reason, 0)


def _rig(**cfg):
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    node_bus = Bus(topo.bus_for("retargeter"), node="retargeter")
    glove_bus = Bus(topo.bus_for("input"), node="input")  # the real glove, in the input slot
    stranger_bus = Bus(topo.bus_joining(), node="stranger")  # a tool on an ephemeral port, as anyone can start
    node = RetargeterNode(RetargeterNodeConfig(with_arm=False, **cfg), node_bus)
    glove, stranger = glove_bus.publisher(keys.GLOVE_FRAME), stranger_bus.publisher(keys.GLOVE_FRAME)
    assert glove.wait_matched(5.0) and stranger.wait_matched(5.0)
    return node, glove, stranger, (node_bus, glove_bus, stranger_bus)


def test_stranger_frames_never_drive_the_hand():
    node, glove, stranger, buses = _rig()
    try:
        real, fake = SyntheticSource(named_script("open")), SyntheticSource(named_script("power_grasp"))
        glove_seqs: list[int] = []
        glove.put(real.sample(0.5, seq=0, t_s=time.time()).to_message())  # the glove runs first
        assert wait_for(lambda: node.tick(0.01) is not None, 3.0)
        for i in range(1, 61):
            t = time.time()
            glove.put(real.sample(0.5, seq=i, t_s=t).to_message())
            # The stranger sends the same source name with higher seqs and later stamps: only the session differs.
            stranger.put(fake.sample(0.5, seq=10_000 + i, t_s=t + 0.001).to_message())
            time.sleep(0.01)
            out = node.tick(0.01)
            if out is not None:
                glove_seqs.append(out["glove_seq"])
        # Every command was retargeted from one of the real glove's frames (seq < 10000), none from the stranger's.
        assert glove_seqs and max(glove_seqs) < 10_000, glove_seqs[-5:]
        assert max(glove_seqs) >= 50  # and the real glove kept driving it
        assert wait_for(lambda: _rejected(node, "foreign.session") >= 50, 3.0), node.bus.counters()[keys.GLOVE_FRAME]
    finally:
        for b in buses:
            b.close()


def test_configured_source_name_and_takeover_after_silence():
    node, glove, stranger, buses = _rig(glove_source="live_glove", source_switch_after_s=0.3)
    try:
        src = SyntheticSource(named_script("open"))

        def frame(seq, name):
            msg = src.sample(0.5, seq=seq, t_s=time.time()).to_message()
            msg["source"] = name
            return msg

        for i in range(5):
            glove.put(frame(i, "synthetic"))  # the wrong source name, even from the input slot
            time.sleep(0.01)
        assert wait_for(lambda: _rejected(node, "foreign.source") == 5, 3.0)
        assert node.tick(0.01) is None
        for i in range(5, 10):
            glove.put(frame(i, "live_glove"))
            time.sleep(0.01)
        assert wait_for(lambda: node.tick(0.01) is not None, 3.0)
        # A restarted glove program (a new session) is followed once the old one has been silent long enough.
        time.sleep(0.4)
        stranger.put(frame(100, "live_glove"))
        assert wait_for(lambda: (node.bus.last_received(keys.GLOVE_FRAME) or {}).get("session") == buses[2].session_id, 3.0)
    finally:
        for b in buses:
            b.close()
