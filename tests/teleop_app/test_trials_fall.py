"""Fall detection on synthetic robot_state sequences: held objects never fall, a drop is dated to when the hand let go."""
import numpy as np
import pytest

from teleop_app.trials import FallDetector, FallDetectorConfig

RATE_HZ = 100.0
HELD_Z = 0.50
TABLE_Z = 0.28  # object centre when resting on the table


def _state(t: float, z: float, in_hand: bool, on_table: bool = False, x: float = 0.45) -> dict:
    return {"sim_time_s": t, "object_pos": np.array([x, 0.0, z]),
            "contacts": {"hand_object_contact": in_hand, "object_on_table": on_table}}


def _run(det: FallDetector, states):
    for s in states:
        ev = det.update(s, s["sim_time_s"])
        if ev is not None:
            return ev
    return None


def _drop(release_t: float, end_t: float = 4.0):
    """Held until release_t, then free fall onto the table."""
    for i in range(int(end_t * RATE_HZ)):
        t = i / RATE_HZ
        if t < release_t:
            yield _state(t, HELD_Z, True)
        else:
            z = max(HELD_Z - 0.5 * 9.81 * (t - release_t) ** 2, TABLE_Z)
            yield _state(t, z, False, on_table=z <= TABLE_Z)


def test_a_held_object_never_falls():
    rng = np.random.default_rng(0)
    states = []
    for i in range(int(10 * RATE_HZ)):
        t = i / RATE_HZ
        # Contact flickers off for up to 0.2 s at a time (a regrasp), while the object jitters in the hand.
        flicker = (i % 150) >= 130
        states.append(_state(t, HELD_Z + rng.normal(0, 0.003), not flicker, x=0.45 + 0.02 * np.sin(t)))
    assert _run(FallDetector(), states) is None


@pytest.mark.parametrize("release_t", [0.75, 1.5, 2.23])
def test_a_dropped_object_falls_at_the_release(release_t):
    ev = _run(FallDetector(), _drop(release_t))
    assert ev is not None
    assert abs(ev.t_s - release_t) <= 0.1
    assert ev.detected_t_s - ev.t_s == pytest.approx(0.3, abs=0.02)  # confirmed after out_of_hand_s
    assert ev.reason in ("away", "on_table")


def test_contact_lost_but_object_still_in_place_is_not_a_fall_until_it_moves():
    # Contact sensing drops out for 1 s with the object where it was, then it slides 10 cm away.
    states = [_state(i / RATE_HZ, HELD_Z, True) for i in range(100)]
    states += [_state(1.0 + i / RATE_HZ, HELD_Z, False) for i in range(100)]
    states += [_state(2.0 + i / RATE_HZ, HELD_Z, False, x=0.55) for i in range(50)]
    ev = _run(FallDetector(), states)
    assert ev is not None and ev.t_s == pytest.approx(1.0) and ev.detected_t_s == pytest.approx(2.0)


def test_an_object_on_the_table_before_the_grasp_is_not_a_fall():
    # A grasp task: the object rests on the table, is touched briefly, and only later lifted and dropped.
    states = [_state(i / RATE_HZ, TABLE_Z, False, on_table=True) for i in range(100)]
    states += [_state(1.0 + i / RATE_HZ, TABLE_Z, True, on_table=True) for i in range(10)]  # touched, not lifted
    states += [_state(1.1 + i / RATE_HZ, TABLE_Z, False, on_table=True) for i in range(100)]
    det = FallDetector()
    assert _run(det, states) is None and not det.armed
    lifted = [_state(2.1 + i / RATE_HZ, HELD_Z, True) for i in range(50)]
    assert _run(det, lifted) is None and det.armed
    ev = _run(det, [_state(2.6 + i / RATE_HZ, TABLE_Z, False, on_table=True) for i in range(50)])
    assert ev is not None and ev.t_s == pytest.approx(2.6) and ev.reason == "on_table"


def test_palm_position_and_floor_are_used_when_configured():
    det = FallDetector(FallDetectorConfig(out_of_hand_s=0.1, away_m=0.05, min_z_m=0.1, armed_at_start=True))
    # The robot reports the palm: 8 cm away from it counts as gone even though the object never moved.
    s = _state(0.0, HELD_Z, False)
    s["contacts"]["palm_pos"] = [0.45, 0.0, HELD_Z + 0.08]
    assert det.update(s, 0.0) is None
    s2 = dict(s, sim_time_s=0.15)
    assert det.update(s2, 0.15).reason == "away"
    det = FallDetector(FallDetectorConfig(out_of_hand_s=0.1, min_z_m=0.1, armed_at_start=True))
    det.update(_state(0.0, 0.05, False), 0.0)
    assert det.update(_state(0.2, 0.05, False), 0.2).reason == "below_min_z"
    with pytest.raises(ValueError):
        FallDetectorConfig(away_m=0.0)


def test_an_object_against_the_back_of_the_hand_is_not_held():
    """The grasp test (palm or two fingertips), not any contact (issue 15, item 2)."""
    from teleop_app.trials.fall import grasped

    back = {"hand_object_contact": True, "palm_contact": False, "fingertip_contact": [False, False, True, False]}
    assert not grasped(back)
    assert grasped(dict(back, palm_contact=True)) and grasped(dict(back, fingertip_contact=[True, False, True, False]))
    assert grasped({"hand_object_contact": True})  # a robot that reports no palm/fingertip contacts
    det = FallDetector()
    states = [{"sim_time_s": i / RATE_HZ, "object_pos": np.array([0.45, 0.0, HELD_Z]), "contacts": back}
              for i in range(200)]
    assert _run(det, states) is None and not det.armed and not det.ever_held
