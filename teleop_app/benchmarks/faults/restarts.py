"""Restarts (issue 16 item 2): a robot killed with SIGKILL and respawned by the launcher holds in E-STOP from its first
state (with a console republishing, and headless with the E-STOP sent once), and the retargeter re-anchors on it."""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from teleop_app.benchmarks.faults.report import elapsed_ms, fault_result, round_ms
from teleop_app.benchmarks.faults.rig import Console, Rig, is_estop

REANCHOR_RAD, REANCHOR_WITHIN_S = 0.05, 0.5


def fault_robot_restart(rig: Rig, observe_s: float = 3.0) -> list[dict[str, Any]]:
    """Kill -9 the robot while E-STOP is on (the console republishing at 1 Hz) and the glove streams; the launcher
    respawns it. The new robot must hold until it has the config (then stay in E-STOP), and the retargeter must
    re-anchor on the new robot's pose (its next commands start where the robot is)."""
    rig.glove.resume()
    rig.wait_following()
    time.sleep(2.0)  # the operator moves the arm away from home
    console = rig.console("console")
    console.send(estop=True)
    console.republish(1.0)
    rig.log.wait(is_estop, time.monotonic(), 2.0)
    before = rig.log.latest()
    time.sleep(0.3)
    t_kill = time.monotonic()
    rig.kill("robot")
    # The respawned robot's first state this bus hears: its clock starts at 0, below the killed one's (this bus
    # redials it within a second, so on a loaded machine its sim time may be past 0.5 s by then).
    last_sim = (before or {}).get("sim_time_s", 0.0)
    first = rig.log.wait(lambda m: m["sim_time_s"] < last_sim - 0.2, t_kill, 60.0)
    results: list[dict[str, Any]] = []
    if first is None:
        _release(rig, console)  # the faults after this one need a robot out of E-STOP
        return [fault_result(2, "robot_restart_holds", "a restarted robot holds until it has a current config", False),
                fault_result(2, "retargeter_reanchors", "after a robot restart the arm command starts at the robot", False)]
    time.sleep(observe_s)
    new_states = [(a, m) for a, m in rig.log.since(first) if m["sim_time_s"] < observe_s + 1.0]
    moving = [m for _, m in new_states if m["command_source"] in ("teleop", "controller")]
    not_estop = [m for _, m in new_states if not is_estop(m)]
    t_estop = next((a for a, m in new_states if is_estop(m)), None)
    results.append(fault_result(
        2, "robot_restart_holds", "a restarted robot is in E-STOP from its first state (the rig's e-stop file), "
        "never following teleop", bool(new_states) and not moving and not not_estop,
        None if t_estop is None else (t_estop - first) * 1e3, states_following_teleop=len(moving),
        states_not_estop=len(not_estop), states_observed=len(new_states), restart_s=round(first - t_kill, 2)))
    if rig.with_arm:
        # Once the retargeter has the new robot's state its command should start at the robot's arm (the operator's
        # motion then moves it on): the first command within REANCHOR_RAD of it, in the first REANCHOR_WITHIN_S.
        home = np.asarray(new_states[0][1]["arm_q"])
        gaps = [(a, float(np.max(np.abs(m["arm_q_target"] - home)))) for a, m in rig.log.since(first, commands=True)
                if a <= first + REANCHOR_WITHIN_S and m.get("arm_q_target") is not None]
        hit = next((a for a, g in gaps if g < REANCHOR_RAD), None)
        away = float(np.max(np.abs(np.asarray(before["arm_q"]) - home))) if before is not None else None
        results.append(fault_result(
            2, "retargeter_reanchors", f"after a robot restart an arm command starts where the robot is (within "
            f"{REANCHOR_RAD} rad, in {REANCHOR_WITHIN_S} s)", hit is not None,
            None if hit is None else (hit - first) * 1e3,
            command_gap_min_rad=round(min(g for _, g in gaps), 4) if gaps else None,
            arm_away_from_home_before_rad=None if away is None else round(away, 3)))
    _release(rig, console)
    return results


def _release(rig: Rig, console: Console) -> None:
    """Stop the console's republish and release the E-STOP from a console that acknowledges it first."""
    console.close()
    release = rig.console("console-release")
    release.send(estop=True)
    release.send(estop=False)
    rig.log.wait(lambda m: not is_estop(m), time.monotonic(), 3.0)


def fault_headless_robot_restart(rig: Rig, observe_s: float = 2.0) -> dict[str, Any]:
    """A headless rig (the robot with require_config=false, no console republishing): the E-STOP is sent once, then
    the robot is killed with SIGKILL and respawned while the glove streams. The new robot must hold in E-STOP from
    its first state (it starts from the kept e-stop state), and the publisher that engaged it can still release it."""
    rig.glove.resume()
    rig.wait_following()
    time.sleep(1.0)
    client = rig.console("headless-client")
    client.send(estop=True)
    engaged = rig.log.wait(is_estop, time.monotonic(), 2.0)
    time.sleep(0.3)
    t_kill = time.monotonic()
    rig.kill("robot")
    # The respawned robot's clock starts at 0: a state below the killed one's last sim time is the new robot's
    # (this bus redials it within a second, so its very first states may go unseen: first_seen_seq says how many).
    last_sim = (rig.log.latest() or {}).get("sim_time_s", 0.0)
    first = rig.log.wait(lambda m: m["sim_time_s"] < last_sim - 0.2, t_kill, 60.0)
    if engaged is None or first is None:
        return fault_result(2, "headless_robot_restart_keeps_estop", "a respawned headless robot starts in E-STOP", False,
                            engaged=engaged is not None, respawned=first is not None)
    time.sleep(observe_s)
    new_states = [m for a, m in rig.log.since(first) if a <= first + observe_s]
    moving = [m for m in new_states if m["command_source"] in ("teleop", "controller")]
    not_estop = [m for m in new_states if not is_estop(m)]
    t_release = time.monotonic()
    client.send(estop=False)
    released = rig.log.wait(lambda m: m["command_source"] == "teleop", t_release, 5.0)
    return fault_result(2, "headless_robot_restart_keeps_estop", "a respawned headless robot (E-STOP sent once) is in "
                        "E-STOP from its first state; its publisher can release it", bool(new_states) and not not_estop
                        and released is not None, None, states_following_teleop=len(moving),
                        states_not_estop=len(not_estop), states_observed=len(new_states),
                        first_seen_seq=new_states[0]["seq"] if new_states else None,
                        restart_s=round(first - t_kill, 2), release_ms=round_ms(elapsed_ms(released, t_release)))
