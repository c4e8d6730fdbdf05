"""The Anygrasp yardstick: a goal is never one the present state already meets, and a start that cannot hold is
redrawn (the reason holding still used to "reach" goals and some episodes dropped in under a second)."""
import dataclasses
import hashlib
from pathlib import Path

import numpy as np

from controller.experts.anygrasp_env import AnygraspConfig, AnygraspTask, GoalConfig, WristConfig
from controller.grasps import SHIPPED_GRASP_DIR, GraspCache

REPO = Path(__file__).resolve().parents[2]


def shipped(name: str = "cube_large") -> GraspCache:
    return GraspCache.load(Path(SHIPPED_GRASP_DIR) / f"{name}.npz")


def still_config(**changes) -> AnygraspConfig:
    """No randomization, palm up, no wrist motion: the state after reset is the start grasp exactly."""
    return dataclasses.replace(AnygraspConfig(domain_randomization=False, validate_start_s=0.0,
                                              wrist=WristConfig(orientation="palm_up", moving=False)), **changes)


def test_a_goal_the_start_state_already_meets_is_refused():
    base = shipped().subset([0, 0, 0])
    base.hand_q[1, 5] += 0.35  # grasp metric 0.35 from the start (>= min_distance 0.3), yet inside the reach test
    base.object_pos[2, 0] += 0.04  # a real goal: 4 cm away
    task = AnygraspTask(still_config(goal=GoalConfig(unreached_margin=1.0)), base, seed=0)
    for seed in range(25):
        task.rng = np.random.default_rng(seed)
        task.reset(start_index=0)
        assert task.satisfied(np.array([1]))[0]  # the near-duplicate is met where the hand already is ...
        assert task.goal_index == 2  # ... so it is never the goal


def test_a_goal_within_the_margin_is_refused_and_every_shipped_goal_is_unmet_at_the_start():
    task = AnygraspTask(still_config(), shipped(), seed=3)
    margin = task.cfg.goal.unreached_margin
    assert margin >= 1.0
    for _ in range(30):
        task.reset()
        assert not task.satisfied(np.array([task.goal_index]), margin)[0]
        pos_err, rot_err, q_err = task.goal_errors()
        g = task.cfg.goal
        assert not (pos_err < g.reach_pos_m and rot_err < g.reach_rot_rad and np.linalg.norm(q_err) < g.reach_hand_q_rad)


def test_a_start_that_cannot_hold_is_redrawn_and_counted():
    good = shipped()
    bad = good.subset([0])
    bad.hand_q[0] = 0.0  # an open, flat hand: the object is not held at all
    bad.object_pos[0] = good.object_pos[0] + np.array([0.0, 0.0, 0.12])  # and it floats past the fingertips
    cache = GraspCache(good.object_name, **{n: np.concatenate([getattr(bad, n), getattr(good.subset(range(1, 40)), n)])
                                            for n in ("hand_q", "object_pos", "object_quat", "contact_points",
                                                      "contact_normals", "finger_mask", "nfo_residual", "source")})
    cfg = AnygraspConfig(domain_randomization=False, validate_start_s=2.0)
    task = AnygraspTask(cfg, cache, seed=0)
    redraws = 0
    for seed in range(60):
        task.rng = np.random.default_rng(seed)
        task.reset()
        redraws += task.start_redraws
        pos, _ = task.world.object_pose_in_hand()
        assert np.linalg.norm(pos - bad.object_pos[0]) > 1e-6  # never the start that cannot hold
    assert redraws > 0  # the bad start was drawn (1 in 40), refused and counted


def test_a_validated_start_replays_exactly_and_holds_still_for_the_validation_time():
    cfg = AnygraspConfig(validate_start_s=2.0)  # randomization and wrist motion on, as the evaluations run
    task = AnygraspTask(cfg, shipped(), seed=11)
    for _ in range(5):
        task.reset()
        for _ in range(20):
            info = task.step_targets(task.world.hand_target)
            assert not info.dropped  # hold still replays the validation: it cannot drop before 2 s


def test_the_evaluations_load_the_committed_caches():
    from teleop_app.evaluation.noisy import NoisyEvalConfig
    from teleop_app.evaluation.records import grasp_cache_digests
    from teleop_app.tasks.scenes import TaskScenesConfig

    assert NoisyEvalConfig().grasp_cache_dir == SHIPPED_GRASP_DIR == TaskScenesConfig().grasp_cache_dir
    path = Path(SHIPPED_GRASP_DIR) / "cube_large.npz"
    assert path.is_relative_to(REPO) and path.is_file()
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    assert grasp_cache_digests(NoisyEvalConfig().grasp_cache_dir, ["cube_large"]) == {"cube_large": digest}
