"""Schema-valid-looking but degenerate messages (issue 16, items 5-7): a zero wrist quaternion, an oversized trace,
out-of-range settings. Each is refused and counted where it arrives; the node process keeps running and working."""
from __future__ import annotations

import time

import numpy as np
import pytest

from controller.model import GuidanceSettings
from controller.world import DEFAULT_HAND_Q, HAND_Q_LOWER, HAND_Q_UPPER, HandKinematics
from helpers import save_toy_checkpoint, wait_for
from node_process import Heartbeats, start_node, stop_node
from teleop_app.bus import Bus, SchemaError, encode, find_free_base_port, keys, validate
from teleop_app.bus.codec import MAX_MESSAGE_BYTES
from teleop_app.bus.examples import example
from teleop_app.glove.scripts import named_script
from teleop_app.glove.synthetic import SyntheticSource
from teleop_app.nodes.guidance import GuidanceNode, GuidanceNodeConfig
from teleop_app.topology import NODE_TABLE, TopologyConfig
from web.settings import ConsoleSettings

DEGENERATE_QUATS = {
    "zero": [0.0, 0.0, 0.0, 0.0],
    "tiny": [1e-12, 0.0, 0.0, 0.0],
    "huge": [3e38, 3e38, 0.0, 0.0],  # finite float32 entries whose float32 norm overflows
    "far from unit": [3.0, 0.0, 0.0, 0.0],
}


@pytest.mark.parametrize("quat", DEGENERATE_QUATS.values(), ids=DEGENERATE_QUATS.keys())
def test_schema_refuses_degenerate_quaternions(quat):
    msg = dict(example("glove_frame"), wrist_quat=np.asarray(quat, dtype=np.float64))
    with pytest.raises(SchemaError) as err:
        validate("glove_frame", msg)
    assert err.value.code == "not_unit"
    # Within the tolerance a consumer normalises: a float32 round-off is not a fault.
    ok = dict(example("glove_frame"), wrist_quat=np.asarray([1.001, 0.0, 0.0, 0.0], dtype=np.float32))
    validate("glove_frame", ok)


def test_retargeter_process_survives_zero_wrist_quaternions(tmp_path):
    """A tracker that loses the hand sends a zero quaternion: the retargeter node counts it and keeps commanding."""
    base = find_free_base_port(len(NODE_TABLE))
    topo = TopologyConfig(base_port=base)
    proc = start_node("retargeter", base, ["with_arm=false"], tmp_path / "retargeter.log")
    glove_bus = Bus(topo.bus_for("input"), node="input")
    try:
        beats = Heartbeats(glove_bus, "retargeter")
        commands: list[dict] = []
        glove_bus.subscribe(keys.TELEOP_COMMAND, commands.append)
        pub = glove_bus.publisher(keys.GLOVE_FRAME)
        assert pub.wait_matched(30.0), "the retargeter process never subscribed"
        source = SyntheticSource(named_script("power_grasp"))
        seq = 0

        def frame(quat=None) -> dict:
            nonlocal seq
            seq += 1
            msg = dict(source.sample(1.0 + 0.01 * seq, seq=seq, t_s=time.time()).to_message())
            if quat is not None:
                msg["wrist_quat"] = np.asarray(quat, dtype=np.float32)
            return msg

        # First frames degenerate (the calibration would anchor on them), then good, then degenerate again.
        for _ in range(5):
            for quat in DEGENERATE_QUATS.values():
                pub.put_raw(encode(frame(quat)))
            time.sleep(0.02)
        for _ in range(20):
            pub.put(frame())
            time.sleep(0.02)
        assert wait_for(lambda: commands, 10.0), "good frames after degenerate ones produced no command"
        # A tracker that keeps sending them: the node's health says why nothing is commanded.
        statuses: set[str] = set()
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and not any("schema.not_unit" in st for st in statuses):
            for quat in DEGENERATE_QUATS.values():
                pub.put_raw(encode(frame(quat)))
            time.sleep(0.05)
            statuses.add(str((beats.get() or {}).get("status")))
        assert any(st.startswith("degraded: glove frames refused (schema.not_unit") for st in statuses), statuses
        assert proc.poll() is None, (tmp_path / "retargeter.log").read_text()[-3000:]
        n_bad = 10 * len(DEGENERATE_QUATS)
        assert wait_for(lambda: beats.rejected(keys.GLOVE_FRAME, "schema.not_unit") >= n_bad, 5.0), beats.get()
        # Still working: a good frame after the faults becomes a command from that frame.
        last = frame()
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not any(c["glove_seq"] == last["seq"] for c in commands):
            pub.put(last)
            time.sleep(0.05)
        assert any(c["glove_seq"] == last["seq"] for c in commands)
    finally:
        glove_bus.close()
        stop_node(proc)


# ---- guidance: trace, publish failures, settings ranges ---------------------------------------------------------

@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    import torch

    torch.manual_seed(0)
    return save_toy_checkpoint(tmp_path_factory.mktemp("ckpt"))


def _robot_state(q):
    return dict(sim_time_s=0.0, hand_q=q, hand_qd=np.zeros(16), hand_q_target=q, keypoints=HandKinematics().keypoints(q),
                arm_q=np.zeros(7), arm_q_target=np.zeros(7), object_name="cube_large", object_pos=np.zeros(3),
                object_quat=np.array([1.0, 0, 0, 0]), contacts={}, command_source="teleop", stale=False)


def _command(q, seq, trace=None):
    msg = dict(glove_seq=0, hand_q_target=q, keypoints=HandKinematics().keypoints(q), wrist_pos=np.zeros(3),
               wrist_quat=np.array([1.0, 0, 0, 0]), seq=seq, t_s=time.time())
    if trace is not None:
        msg["trace"] = trace
    return msg


def _app_config(seq, **kw):
    fields = ConsoleSettings(assist=True, guidance_strength=0.5, ddim_steps=8).app_config_fields(extra_fields=())
    return dict(schema="app_config", v=1, seq=seq, t_s=time.time(), **{**fields, **kw})


def _command_just_under_the_limit(q) -> bytes:
    """A teleop command whose trace brings it 300 bytes under the codec's 4 MiB: it decodes, but the action built
    from it (the trace plus the action's own arrays) would not fit."""
    trace = {f"stamp_{i:02d}_" + "x" * 200_000: i for i in range(20)}  # few, long keys: quick to decode
    trace["pad"] = 0
    for _ in range(3):
        size = len(encode({"schema": "teleop_command", "v": 1, **_command(q, 1, trace)}))
        pad = trace.pop("pad") if isinstance(trace.get("pad"), str) else ""
        trace["pad"] = "p" * max(0, len(pad) + MAX_MESSAGE_BYTES - 300 - size)
    payload = encode({"schema": "teleop_command", "v": 1, **_command(q, 1, trace)})
    assert MAX_MESSAGE_BYTES - 400 < len(payload) <= MAX_MESSAGE_BYTES - 200
    return payload


def test_oversized_trace_is_refused_and_the_guidance_process_keeps_acting(tmp_path, checkpoint):
    """A teleop command whose trace would make the action exceed the codec's 4 MiB is refused at the bus."""
    base = find_free_base_port(len(NODE_TABLE))
    topo = TopologyConfig(base_port=base)
    proc = start_node("guidance", base, [f"guidance.checkpoint={checkpoint}"], tmp_path / "guidance.log")
    bus = Bus(topo.bus_for("robot"), node="robot")
    try:
        beats = Heartbeats(bus, "guidance")
        actions: list[dict] = []
        bus.subscribe(keys.CONTROLLER_ACTION, actions.append)
        state_pub, cmd_pub = bus.publisher(keys.ROBOT_STATE), bus.publisher(keys.TELEOP_COMMAND)
        assert cmd_pub.wait_matched(60.0) and state_pub.wait_matched(10.0), "the guidance process never subscribed"
        q = np.clip(DEFAULT_HAND_Q + 0.3, HAND_Q_LOWER, HAND_Q_UPPER)
        payload = _command_just_under_the_limit(q)
        seq = 1
        deadline = time.monotonic() + 8.0
        while time.monotonic() < deadline and beats.rejected(keys.TELEOP_COMMAND, "schema.too_large") < 3:
            state_pub.publish(**_robot_state(DEFAULT_HAND_Q))
            cmd_pub.put_raw(payload)
            time.sleep(0.15)
        assert beats.rejected(keys.TELEOP_COMMAND, "schema.too_large") >= 3, beats.get()
        assert proc.poll() is None, (tmp_path / "guidance.log").read_text()[-3000:]
        # Still acting on ordinary commands.
        n0 = len(actions)
        for _ in range(30):
            seq += 1
            state_pub.publish(**_robot_state(DEFAULT_HAND_Q))
            cmd_pub.put(dict(schema="teleop_command", v=1, **_command(q, seq, {"command_ns": 1})))
            time.sleep(0.05)
        assert wait_for(lambda: len(actions) > n0, 5.0), "no action after the oversized traces"
        assert proc.poll() is None
    finally:
        bus.close()
        stop_node(proc)


def test_a_message_too_large_to_send_is_counted_not_raised():
    bus = Bus(TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE))).bus_for("console"), node="console")
    try:
        pub = bus.publisher(keys.TRIAL_EVENT)
        out = pub.publish(trial_id="t", participant="p", condition="c", task="free", event="note",
                          data={"text": "x" * (5 * 1024 * 1024)})
        assert out is None
        assert pub.counts()["publish_failed"] == {"codec.too_large": 1}
        assert bus.counters()[keys.TRIAL_EVENT]["publish_failed_total"] == 1
        assert pub.publish(trial_id="t", participant="p", condition="c", task="free", event="note") is not None
        assert pub.counts()["published"] == 1
    finally:
        bus.close()


@pytest.mark.parametrize("field,value", [("ddim_steps", 1000), ("ddim_steps", 0), ("guidance_strength", 1e6)])
def test_schema_refuses_settings_out_of_range(field, value):
    with pytest.raises(SchemaError) as err:
        validate("app_config", _app_config(1, **{field: value}))
    assert err.value.code == "out_of_range"


def test_guidance_refuses_ddim_1000_and_reports_degraded_when_it_cannot_act(checkpoint):
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    node_bus = Bus(topo.bus_for("guidance"), node="guidance")
    other = Bus(topo.bus_for("robot"), node="robot")
    try:
        node = GuidanceNode(GuidanceNodeConfig(guidance=GuidanceSettings(checkpoint=str(checkpoint), ddim_steps=8)), node_bus)
        beats = Heartbeats(other, "guidance")
        state_pub, cmd_pub = other.publisher(keys.ROBOT_STATE), other.publisher(keys.TELEOP_COMMAND)
        cfg_pub = other.publisher(keys.APP_CONFIG)
        for p in (state_pub, cmd_pub, cfg_pub):
            assert p.wait_matched(5.0)
        q = np.clip(DEFAULT_HAND_Q + 0.3, HAND_Q_LOWER, HAND_Q_UPPER)
        seq = 0

        def ticks(n=10):
            nonlocal seq
            out = []
            for _ in range(n):
                seq += 1
                state_pub.publish(**_robot_state(DEFAULT_HAND_Q))
                cmd_pub.put(dict(schema="teleop_command", v=1, **_command(q, seq)))
                time.sleep(0.02)
                out.append(node.tick())
            return [a for a in out if a is not None]

        # ddim_steps=1000 (as the client sent it): refused and counted, the node acts on its settings.
        cfg_pub.put_raw(encode(_app_config(1, ddim_steps=1000)))
        assert wait_for(lambda: node_bus.counters().get(keys.APP_CONFIG, {}).get("rejected", {})
                        .get("schema.out_of_range"), 5.0)
        acts = ticks()
        assert acts and all(a["ddim_steps"] == 8 for a in acts)
        # A valid message the model cannot follow (an unknown mode): no action, and health says why.
        cfg_pub.put(_app_config(2, mode="no_such_mode"))
        assert wait_for(lambda: (node.bus.last_received(keys.APP_CONFIG) or {}).get("mode") == "no_such_mode", 5.0)
        assert not ticks()
        assert wait_for(lambda: str((beats.get() or {}).get("status", "")).startswith("degraded"), 5.0), beats.get()
        assert "no_such_mode" in beats.get()["status"]
        # Fixed: actions again and health back to ok.
        cfg_pub.put(_app_config(3))
        assert wait_for(lambda: (node.bus.last_received(keys.APP_CONFIG) or {}).get("seq") == 3, 5.0)
        assert ticks()
        assert wait_for(lambda: (beats.get() or {}).get("status") == "ok", 5.0), beats.get()
    finally:
        node_bus.close()
        other.close()
