"""Stale input (issue 16 item 14): when the glove stops the robot holds within 200 ms of its last frame, and when it
resumes the hand eases back instead of jumping."""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from controller.world import HAND_QD_MAX
from teleop_app.benchmarks.faults.report import fault_result, round_ms
from teleop_app.benchmarks.faults.rig import STATE_DT_S, Rig, state_rates

STALE_PROMISE_MS = 200.0
STALE_SLACK_MS = 20.0  # scheduling and delivery on a loaded machine: the hold state is published at the 200 ms
# The robot's hold state (its t_s) after the last frame's own t_s, median over the repeats: one host, one clock.
STALE_STAMP_SLACK_MS = 15.0  # a robot behind real time (a starved CPU) ticks back to back: one tick late


def _is_hold(m: dict[str, Any]) -> bool:
    return m["stale"] or m["command_source"] == "hold"


def fault_glove_stops(rig: Rig, repeats: int = 3, stop_s: float = 2.0, slack_ms: float = STALE_SLACK_MS,
                      stamp_slack_ms: float = STALE_STAMP_SLACK_MS) -> list[dict[str, Any]]:
    """The glove stops (SIGSTOP) while the robot follows it: the hold must come 200 ms after the last frame, and the
    resume after stop_s must ease the hand back, not jump. `slack_ms`: what the check allows beyond the 200 ms for
    the hold state's arrival here; `stamp_slack_ms`: for the median of the hold state's own t_s after the frame's."""
    console = rig.console("console")
    console.send(estop=False, assist=False)
    reactions, stamped, jumps, first_steps = [], [], [], []
    for _ in range(repeats):
        rig.glove.resume()
        if not rig.wait_following():
            break
        time.sleep(1.0)
        t_last = rig.glove.pause()
        t = rig.log.wait(_is_hold, t_last, 2.0)
        if t is not None:
            reactions.append((t - t_last) * 1e3)
            hold = next(m for a, m in rig.log.since(t) if _is_hold(m))
            stamped.append((hold["t_s"] - rig.glove.last_put_t_s) * 1e3)
        time.sleep(stop_s)
        t_resume = time.monotonic()
        rig.glove.resume()
        time.sleep(0.8)
        after = [m for _, m in rig.log.since(t_resume)]
        _, steps = state_rates(after, "hand_q_target")
        if len(steps):
            per_tick = steps.max(axis=1)
            jumps.append(float(per_tick.max()))
            moved = per_tick[per_tick > 1e-9]
            first_steps.append(float(moved[0]) if len(moved) else 0.0)
    rated_step = float(HAND_QD_MAX[0] * STATE_DT_S)
    worst = max(reactions) if reactions else None
    median_stamped = float(np.median(stamped)) if stamped else None
    stale = fault_result(14, "glove_stops_stale_hold", f"hold within {STALE_PROMISE_MS:.0f} ms of the last glove frame "
                         f"(+{slack_ms:.0f} ms for scheduling and delivery; the hold state's own stamp, median, "
                         f"+{stamp_slack_ms:.0f} ms)",
                         len(reactions) == repeats and worst <= STALE_PROMISE_MS + slack_ms
                         and median_stamped <= STALE_PROMISE_MS + stamp_slack_ms, worst,
                         reactions_ms=[round(r, 1) for r in reactions],
                         hold_stamp_after_frame_ms=[round(r, 1) for r in stamped],
                         hold_stamp_median_ms=round_ms(median_stamped))
    resume = fault_result(14, "glove_resumes_ramp", "resume eases back: each tick within the rated speed, the first at "
                          "<= 20 % of it", len(jumps) == repeats and max(jumps) <= rated_step * (1 + 1e-6)
                          and max(first_steps) <= 0.2 * rated_step, None,
                          hand_target_step_max_rad=round(max(jumps), 4) if jumps else None,
                          first_step_rad=round(max(first_steps), 4) if first_steps else None,
                          rated_step_rad=round(rated_step, 4))
    return [stale, resume]
