"""Item 1 of issue 16: an e-stop is never refused. Ordering is per publisher session (a relaunched console is new),
an e-stop is taken whatever its order, a peer's huge seq or future t_s locks nobody out, and only a publisher that has
seen an e-stop can release it. A RobotNode on a real bus, ticked here; consoles are app/config publisher sessions."""
import time

from faults_helpers import config_fields, wait_for
from teleop_app.bus import keys


def _estop_within(rig, timeout_s=2.0):
    return wait_for(lambda: rig.node.tick()["command_source"] == "estop", timeout_s)


def test_estop_from_a_relaunched_console_is_honoured(robot_rig):
    rig = robot_rig(with_arm=False)
    before = rig.bus.publisher(keys.APP_CONFIG)  # the console before kill -9: it had sent 30 settings
    assert before.wait_matched(5.0)
    for _ in range(30):
        before.publish(**config_fields(origin="console:111:aaaa"))
    assert wait_for(lambda: (m := rig.node.bus.last_received(keys.APP_CONFIG)) is not None and m["seq"] == 29, 5.0)
    relaunched = rig.bus.publisher(keys.APP_CONFIG)  # a new process: a new origin, seq from 0
    assert relaunched.wait_matched(5.0)
    relaunched.publish(**config_fields(estop=True, origin="console:222:bbbb"))
    assert _estop_within(rig), "the relaunched console's E-STOP was refused"
    s = rig.node.tick()
    assert s["safety"]["estop"] and s["safety"]["estop_origin"] == "console:222:bbbb"


def test_a_peer_with_a_huge_seq_and_future_time_locks_nobody_out(robot_rig):
    rig = robot_rig(with_arm=False)
    console = rig.bus.publisher(keys.APP_CONFIG)
    peer = rig.bus.publisher(keys.APP_CONFIG)
    assert console.wait_matched(5.0) and peer.wait_matched(5.0)
    console.publish(**config_fields(origin="console:1:c"))
    peer.publish(**config_fields(), seq=2**40, t_s=time.time() + 1e6)  # no origin of its own
    assert wait_for(lambda: (m := rig.node.bus.last_received(keys.APP_CONFIG)) is not None and m["seq"] == 2**40, 5.0)
    console.publish(**config_fields(estop=True, origin="console:1:c"))
    assert _estop_within(rig)
    console.publish(**config_fields(estop=False, origin="console:1:c"))  # and the console can release it again
    assert wait_for(lambda: rig.node.tick()["command_source"] != "estop", 2.0)


def test_an_estop_out_of_order_is_still_honoured(robot_rig):
    rig = robot_rig(with_arm=False)
    console = rig.bus.publisher(keys.APP_CONFIG)
    assert console.wait_matched(5.0)
    console.publish(**config_fields(origin="console:1:c"), seq=100)
    assert wait_for(lambda: (m := rig.node.bus.last_received(keys.APP_CONFIG)) is not None and m["seq"] == 100, 5.0)
    console.publish(**config_fields(estop=True, origin="console:1:c"), seq=50)
    assert _estop_within(rig)


def test_a_console_that_never_saw_the_estop_cannot_release_it(robot_rig):
    rig = robot_rig(with_arm=False)
    a, b = rig.bus.publisher(keys.APP_CONFIG), rig.bus.publisher(keys.APP_CONFIG)
    assert a.wait_matched(5.0) and b.wait_matched(5.0)
    a.publish(**config_fields(estop=True, origin="console:1:a"))
    assert _estop_within(rig)
    sent = b.publish(**config_fields(estop=False, origin="console:2:b"))  # e.g. a stale 1 Hz republish
    assert wait_for(lambda: (m := rig.node.bus.last_received(keys.APP_CONFIG)) is not None and m["seq"] == sent["seq"]
                    and m["extra"]["origin"] == "console:2:b", 5.0)
    states = [rig.node.tick() for _ in range(20)]
    assert {s["command_source"] for s in states} == {"estop"}
    assert states[-1]["safety"]["estop_releases_refused"] >= 1
    b.publish(**config_fields(estop=True, origin="console:2:b"))  # b shows and sends it: acknowledged
    b.publish(**config_fields(estop=False, origin="console:2:b"))
    assert wait_for(lambda: rig.node.tick()["command_source"] != "estop", 2.0)


def test_two_estops_between_ticks_are_both_seen(robot_rig):
    """Every app_config reaches the latch, not only the newest: an e-stop followed at once by another console's
    estop=False republish still holds."""
    rig = robot_rig(with_arm=False)
    a, b = rig.bus.publisher(keys.APP_CONFIG), rig.bus.publisher(keys.APP_CONFIG)
    assert a.wait_matched(5.0) and b.wait_matched(5.0)
    b.publish(**config_fields(origin="console:2:b"))
    a.publish(**config_fields(estop=True, origin="console:1:a"))
    sent = b.publish(**config_fields(estop=False, origin="console:2:b"))
    assert wait_for(lambda: (m := rig.node.bus.last_received(keys.APP_CONFIG)) is not None and m["seq"] == sent["seq"], 5.0)
    assert rig.node.tick()["command_source"] == "estop"


def test_console_banner_shows_what_the_robot_reports():
    from web.panels import estop_banner_text

    held = {"command_source": "estop", "safety": {"estop": True, "estop_origin": "console:9:z"}}
    moving = {"command_source": "teleop", "safety": {"estop": False, "config": "current"}}
    assert "robot reports" in estop_banner_text(True, held)
    assert "not report" in estop_banner_text(True, moving)  # sent but refused or lost: said so
    assert "console:9:z" in estop_banner_text(False, held)  # held by someone else: shown anyway
    assert estop_banner_text(False, moving) == ""
    assert "not confirmed" in estop_banner_text(True, None)
    assert "held" in estop_banner_text(False, {"command_source": "estop"})  # a robot without the safety map


def test_one_teleop_command_with_an_absurd_seq_holds_nothing(robot_rig):
    """Issue 24: one teleop/command with seq 2**63-1 held the robot ~1.1 s (114 real commands refused as stale.seq).
    teleop/command names no publisher session, so every publisher shares one ordering: the bounded seq rule takes the
    next real command (far below it, later in time) as a new epoch at once."""
    from controller.world import HAND_Q_LOWER
    from faults_helpers import command_fields

    rig = robot_rig(with_arm=False, require_config=False)
    hand = HAND_Q_LOWER + 0.2
    for _ in range(5):
        rig.send_teleop(hand)
    odd = rig.bus.publisher(keys.TELEOP_COMMAND)  # another publisher (before issue 24's ACL: any peer)
    assert odd.wait_matched(5.0)
    odd.publish(seq=2**63 - 1, **command_fields(hand))
    assert wait_for(lambda: (m := rig.node.bus.last_received(keys.TELEOP_COMMAND)) is not None and m["seq"] == 2**63 - 1, 5.0)
    t0 = time.monotonic()
    sent = rig.send_teleop(hand)  # the real retargeter's next command (seq 5) is taken at once ...
    assert time.monotonic() - t0 < 0.5 and rig.node.bus.last_received(keys.TELEOP_COMMAND)["seq"] == sent["seq"]
    assert rig.node.tick()["command_source"] == "teleop"
    rejected = rig.robot_bus.counters()[keys.TELEOP_COMMAND].get("rejected", {})
    assert rejected.get("stale.seq", 0) == 0, rejected  # ... and none is refused


def test_a_release_older_than_its_consoles_estop_is_refused_whatever_the_delay(robot_rig):
    """Issue 24 item 3: engage with seq 10, wait past the 1 s publisher-restart rule, release with seq 8 from the
    same console: the robot stays in E-STOP. A release after the e-stop (seq 11) releases it."""
    rig = robot_rig(with_arm=False)
    console = rig.bus.publisher(keys.APP_CONFIG)
    assert console.wait_matched(5.0)
    console.publish(**config_fields(estop=True, origin="console:1:c"), seq=10)
    assert _estop_within(rig)
    time.sleep(1.2)  # longer than LatestValue's restart_after_s: seq 8 now passes as a "restarted publisher"
    console.publish(**config_fields(estop=False, origin="console:1:c"), seq=8)
    assert wait_for(lambda: (m := rig.node.bus.last_received(keys.APP_CONFIG)) is not None and m["seq"] == 8, 5.0)
    states = [rig.node.tick() for _ in range(20)]
    assert {s["command_source"] for s in states} == {"estop"}, "a release older than the e-stop released it"
    assert states[-1]["safety"]["estop_releases_refused"] >= 1
    console.publish(**config_fields(estop=False, origin="console:1:c"), seq=11)
    assert wait_for(lambda: rig.node.tick()["command_source"] != "estop", 2.0)
