import argparse
import bisect
import contextlib
import dataclasses
import logging
import threading
import time

import numpy as np
import pytest

from helpers import wait_for
from teleop_app.bus import Bus, Publisher, find_free_base_port, keys
from teleop_app.commands import replay as replay_cmd
from teleop_app.glove import example_client
from teleop_app.glove.replay import load_glove_recording
from teleop_app.nodes.input import InputNode, InputNodeConfig, make_source
from teleop_app.recording import DEFAULT_RECORDINGS_ROOT
from teleop_app.topology import NODE_TABLE, TopologyConfig

SAMPLE = "pinch_regrasp.dgrec"
# The console's app/config fields but the input choice (input_source, extra), which each test varies.
CONSOLE_FIELDS = dict(assist=False, guidance_strength=1.0, ddim_steps=10, mode="default", object_name="cube_large",
                      estop=False)


@pytest.fixture
def topology() -> TopologyConfig:
    return TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))


class _Collector:
    """Glove frames received by a subscriber, with their arrival times."""

    def __init__(self, bus: Bus) -> None:
        self.msgs: list[dict] = []
        self.arrivals: list[float] = []
        self._lock = threading.Lock()
        bus.subscribe(keys.GLOVE_FRAME, self._on)

    def _on(self, msg: dict) -> None:
        with self._lock:
            self.msgs.append(msg)
            self.arrivals.append(time.monotonic())

    def since(self, n: int) -> list[dict]:
        """The frames received after the first n."""
        with self._lock:
            return self.msgs[n:]


@dataclasses.dataclass
class _RunningInput:
    node: InputNode
    thread: threading.Thread
    got: _Collector  # glove/frame as the retargeter receives it
    config: Publisher  # app/config from the retargeter's side, as the console would send it
    sub_bus: Bus


@contextlib.contextmanager
def _running_input_node(topology, **cfg):
    """An input node (script "demo" unless cfg says otherwise) running in a thread on its bus, and the retargeter's
    bus beside it; the node is stopped, joined and closed on the way out."""
    with Bus(topology.bus_for("retargeter"), node="retargeter") as sub_bus, \
            Bus(topology.bus_for("input"), node="input") as bus:
        got = _Collector(sub_bus)
        config = sub_bus.publisher(keys.APP_CONFIG)
        node = InputNode(InputNodeConfig(**{"script": "demo", **cfg}), bus)
        thread = threading.Thread(target=node.run, daemon=True)
        thread.start()
        try:
            yield _RunningInput(node, thread, got, config, sub_bus)
        finally:
            node.stop()
            thread.join(5)
            node.close()


def _replay_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    replay_cmd.add_arguments(parser)
    return parser.parse_args([*argv, "--insecure"])  # the test's buses are unsecured


def test_input_node_publishes_frames_at_the_configured_rate(topology):
    with Bus(topology.bus_for("retargeter"), node="retargeter") as sub_bus, \
            Bus(topology.bus_for("input"), node="input") as bus:
        got = _Collector(sub_bus)
        cfg = InputNodeConfig(script="precision_pinch", rate_hz=50.0, duration_s=1.2, wait_subscriber_s=5.0,
                              heartbeat_hz=0)
        stats = InputNode(cfg, bus).run()
        time.sleep(0.05)
    n = len(got.msgs)
    assert stats.published == n and stats.invalid == 0
    assert 0.9 * 50 * 1.2 <= n <= 1.1 * 50 * 1.2 + 1
    rate = (n - 1) / (got.arrivals[-1] - got.arrivals[0])
    assert rate == pytest.approx(50.0, rel=0.1)
    seqs = [m["seq"] for m in got.msgs]
    assert seqs == sorted(seqs) and len(set(seqs)) == n
    assert got.msgs[0]["source"] == "synthetic:precision_pinch" and got.msgs[0]["keypoints"].shape == (21, 3)
    assert abs(got.msgs[-1]["t_s"] - time.time()) < 1.0  # stamped with the wall clock, like every bus message


def test_replay_command_publishes_a_sample_on_the_bus_in_real_time(topology, caplog):
    frames, _, _ = load_glove_recording(SAMPLE)
    start_s, speed = 28.0, 4.0
    t0 = frames[0].t_s
    first = bisect.bisect_right([f.t_s - t0 for f in frames], start_s + 1e-9) - 1  # seek: the frame at-or-before
    expected = frames[first:]
    args = _replay_args(SAMPLE, "--speed", str(speed), "--start", str(start_s), "--wait", "5",
                        "--base-port", str(topology.base_port), "--set", "heartbeat_hz=0")
    with Bus(topology.bus_for("retargeter"), node="retargeter") as sub_bus, caplog.at_level(logging.INFO):
        got = _Collector(sub_bus)
        t = time.monotonic()
        assert replay_cmd.main(args) == 0
        wall = time.monotonic() - t
        time.sleep(0.05)
    duration = (frames[-1].t_s - t0 - start_s) / speed
    assert wall >= duration - 0.05 and got.arrivals[-1] - got.arrivals[0] == pytest.approx(duration, abs=0.15)
    # Every frame from the start position to the end, in order, unchanged but for the restamped t_s/seq/source.
    assert len(got.msgs) == len(expected)
    np.testing.assert_array_equal(got.msgs[-1]["keypoints"], expected[-1].keypoints)
    np.testing.assert_array_equal(np.stack([m["wrist_pos"] for m in got.msgs[-50:]]),
                                  np.stack([f.wrist_pos for f in expected[-50:]]))
    assert got.msgs[0]["source"].startswith("replay:")
    assert f"{len(got.msgs)} frames published" in caplog.text


def test_replay_command_refuses_a_path_outside_the_recordings_root(tmp_path, caplog):
    outside = tmp_path / "elsewhere.dgrec"
    outside.write_bytes(b"x")
    with caplog.at_level(logging.ERROR):
        assert replay_cmd.main(_replay_args(str(outside))) == 2
        assert replay_cmd.main(_replay_args("../secret.dgrec")) == 2
    assert "outside the recordings folder" in caplog.text and "'..'" in caplog.text
    # --root moves the allowed folder: the same file is now accepted as far as the path goes (it is no recording).
    with pytest.raises(Exception, match="magic|too short"):
        make_source(InputNodeConfig(source="replay", recording=outside.name, root=str(tmp_path)))
    assert DEFAULT_RECORDINGS_ROOT.name == "recordings"


def test_live_and_unknown_sources_are_refused_with_a_hint():
    with pytest.raises(ValueError, match="example_client"):
        make_source(InputNodeConfig(source="live"))
    with pytest.raises(ValueError, match="unknown input source"):
        make_source(InputNodeConfig(source="kinect"))
    with pytest.raises(ValueError, match="unknown glove script"):
        make_source(InputNodeConfig(script="juggle"))


def test_example_client_really_publishes_in_the_input_slot(topology):
    with Bus(topology.bus_for("retargeter"), node="retargeter") as sub_bus:
        got = _Collector(sub_bus)
        assert example_client.main(["--seconds", "1.0", "--rate-hz", "40", "--base-port", str(topology.base_port), "--insecure"]) == 0
        time.sleep(0.05)
    assert len(got.msgs) >= 10 and {m["source"] for m in got.msgs} == {"example-client"}


def test_input_node_follows_the_consoles_source_gesture_and_replay_transport(topology, tmp_path):
    good = (DEFAULT_RECORDINGS_ROOT / SAMPLE).read_bytes()
    (tmp_path / "good.dgrec").write_bytes(good)
    (tmp_path / "garbage.dgrec").write_bytes(b"not a recording at all")
    with _running_input_node(topology, rate_hz=50.0, root=str(tmp_path), heartbeat_hz=10.0) as rig:
        node, thread, got, config = rig.node, rig.thread, rig.got, rig.config
        health = rig.sub_bus.latest(keys.health("input"))
        assert config.wait_matched(5.0)
        transport = dict(replay_playing=True, replay_speed=1.0, replay_loop=True, replay_seek_s=0.0,
                         replay_seek_seq=0)

        def send(source, **extra):
            config.publish(**CONSOLE_FIELDS, input_source=source, extra={**transport, **extra})

        def sources_since(n):
            return {m["source"] for m in got.since(n)}

        assert wait_for(lambda: len(got.msgs) > 5)
        send("synthetic", gesture="power_grasp")
        n = len(got.msgs)
        assert wait_for(lambda: "synthetic:power_grasp" in sources_since(n)), sources_since(n)
        send("replay", recording="good.dgrec", gesture="power_grasp")
        n = len(got.msgs)
        assert wait_for(lambda: any(s.startswith("replay:") for s in sources_since(n)))
        assert node.status.startswith("ok: replay of good.dgrec") and "playing" in node.status
        # Pause: the stream stops; a seek while paused moves the position and sends the frame there.
        send("replay", recording="good.dgrec", replay_playing=False)
        assert wait_for(lambda: node.source.paused)
        time.sleep(0.1)
        n = len(got.msgs)
        time.sleep(0.3)
        assert len(got.msgs) == n, "a paused replay kept publishing"
        send("replay", recording="good.dgrec", replay_playing=False, replay_seek_s=10.0, replay_seek_seq=1)
        assert wait_for(lambda: abs(node.source.position_s() - 10.0) < 0.05)
        assert wait_for(lambda: len(got.msgs) == n + 1), "the seek did not send the frame at its position"
        # Replayed frames carry their position in the recording (the console's Seek slider shows it).
        assert got.msgs[-1]["replay_t_s"] == pytest.approx(10.0, abs=0.05)
        send("replay", recording="good.dgrec", replay_playing=True, replay_speed=2.0, replay_seek_seq=1)
        assert wait_for(lambda: node.source.speed == 2.0 and not node.source.paused)
        # A file that is no recording, and one that is gone: reported in the heartbeat, no crash, no frames.
        for name in ("garbage.dgrec", "missing.dgrec"):
            send("replay", recording=name)
            # The lambda is polled within this iteration, so it sees this `name`.
            hb = wait_for(lambda: (h := health.get(1.0)) is not None and name in h["status"] and h, 5.0)  # noqa: B023
            assert hb and hb["status"].startswith("error"), hb
            time.sleep(0.1)
            n = len(got.msgs)
            time.sleep(0.2)
            assert len(got.msgs) == n and thread.is_alive()
        # Live: the external program publishes, so the node publishes nothing.
        send("live")
        assert wait_for(lambda: node.status.startswith("live"))
        send("synthetic", gesture="open")
        n = len(got.msgs)
        assert wait_for(lambda: "synthetic:open" in sources_since(n))
        seqs = [m["seq"] for m in got.msgs]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs), "seq went back across source switches"
    assert not thread.is_alive()


def test_a_bad_initial_recording_is_reported_by_a_rig_node_not_fatal(topology, tmp_path):
    (tmp_path / "garbage.dgrec").write_bytes(b"not a recording at all")
    cfg = InputNodeConfig(source="replay", recording="garbage.dgrec", root=str(tmp_path), heartbeat_hz=0)
    with Bus(topology.bus_for("input"), node="input") as bus:
        with pytest.raises(Exception, match="magic|too short"):
            InputNode(cfg, bus)  # `dexgen replay FILE`: the operator is told at once
        node = InputNode(cfg, bus, lenient=True)  # `dexgen node input` in a rig: shown, waits for the console
        assert node.status.startswith("error: replay 'garbage.dgrec'") and node.source is None
        node.close()


def test_live_relays_the_device_program_while_an_input_node_holds_the_slot(topology, caplog):
    """Issue 15, item 8: with `dexgen run`'s input node up, the documented device program still works: it joins the
    rig, and its frames reach glove/frame only while the console's source is live."""
    with _running_input_node(topology, rate_hz=30.0, heartbeat_hz=0.0) as rig:
        node, got, config = rig.node, rig.got, rig.config

        def device(seconds):
            out = []
            t = threading.Thread(target=lambda: out.append(example_client.main(
                ["--seconds", str(seconds), "--rate-hz", "40", "--base-port", str(topology.base_port),
                 "--insecure"])))
            t.start()
            return t, out

        def sources_since(n):
            return [m["source"] for m in got.since(n)]

        assert config.wait_matched(5.0)
        config.publish(**CONSOLE_FIELDS, input_source="synthetic", extra={"gesture": "demo"})
        assert wait_for(lambda: len(got.msgs) > 5)
        # Synthetic selected: the device program runs (no traceback: the slot is taken, it joins) but is not relayed.
        with caplog.at_level(logging.INFO):
            t, out = device(1.5)
            t.join(20)
        assert out == [0] and "input slot is taken" in caplog.text
        assert "example-client" not in sources_since(0)
        # Live selected: the input node stops its own source and relays the device's frames.
        config.publish(**CONSOLE_FIELDS, input_source="live", extra={})
        assert wait_for(lambda: node.kind == "live")
        n = len(got.msgs)
        t, out = device(3.0)
        t.join(20)
        live = sources_since(n)
        assert out == [0] and live.count("example-client") >= 20 and set(live) == {"example-client"}
        seqs = [m["seq"] for m in got.msgs]
        assert seqs == sorted(seqs), "the relayed stream's seq went back"
        assert node.relayed >= 20 and node.status.startswith("live: relaying")


def test_replay_join_refuses_while_the_input_node_plays_and_is_relayed_when_live(topology, caplog):
    """Issue 15, item 9: `dexgen replay FILE --join` beside a running input node never "publishes" frames that are
    all dropped as stale.seq: it refuses with the reason, or (console on live) goes through the relay."""
    with _running_input_node(topology, rate_hz=30.0, heartbeat_hz=5.0) as rig:
        node, got, config = rig.node, rig.got, rig.config
        args = _replay_args(SAMPLE, "--join", "--duration", "2", "--speed", "2", "--base-port",
                            str(topology.base_port), "--set", "heartbeat_hz=0")
        current = {"input_source": "synthetic", "extra": {"gesture": "demo"}}
        done = threading.Event()

        def console():  # as the console does: app_config on every change and once a second
            while not done.wait(0.3):
                config.publish(**CONSOLE_FIELDS, **current)

        republish = threading.Thread(target=console, daemon=True)
        republish.start()
        try:
            assert config.wait_matched(5.0)
            with caplog.at_level(logging.INFO):
                assert replay_cmd.main(args) == 1
            assert "playing its own input (synthetic)" in caplog.text and "nothing published" in caplog.text
            current.update(input_source="live", extra={})
            assert wait_for(lambda: node.kind == "live")
            n = len(got.msgs)
            with caplog.at_level(logging.INFO):
                assert replay_cmd.main(args) == 0
            time.sleep(0.2)
            relayed = got.since(n)
            assert len(relayed) > 30 and all(m["source"].startswith("replay:") for m in relayed)
            assert node.relayed == len(relayed)
        finally:
            done.set()
