"""The MPC expert plans on the task's own MuJoCo model: its predictions match the simulator, and in closed loop it
lowers its cost below holding still."""
from pathlib import Path

import numpy as np
import pytest

from controller.experts.anygrasp_env import AnygraspConfig, AnygraspTask, WristConfig, goal_features
from controller.experts.loading import check_expert, load_expert
from controller.experts.mpc import ROBUST_MPC, MPCConfig, MPCExpert
from controller.grasps import SHIPPED_GRASP_DIR, GraspCache


def toy_task(seed: int = 0) -> AnygraspTask:
    cache = GraspCache.load(Path(SHIPPED_GRASP_DIR) / "cube_large.npz")
    cfg = AnygraspConfig(domain_randomization=False, validate_start_s=0.0, episode_len_s=2.0,
                         wrist=WristConfig(orientation="palm_up", moving=False))
    return AnygraspTask(cfg, cache, seed=seed)


def plain_config(**kw) -> MPCConfig:
    """The default planner (the mean target only, no grasp constraint), with `kw` on top."""
    return MPCConfig(**kw)


def act(expert, task):
    obs = task.world.history.flat()
    pos, quat = task.world.object_pose_in_hand()
    return expert.act(obs, goal_features(obs, pos, quat, *task.goal))


def test_predictions_match_the_simulator_without_randomization():
    task = toy_task()
    task.reset()
    mpc = MPCExpert(cfg=MPCConfig(rollouts=4, horizon_steps=1, plan_timestep_s=0.0))  # the world's own physics
    mpc.attach(task, seed=0)
    o = task.world.layout.object_qpos
    for _ in range(5):
        q = act(mpc, task)
        qpos, _ = mpc.predict(q[None, None])
        task.step_targets(q)
        assert np.abs(qpos[0, 0, task.world.layout.hand_qpos] - task.world.hand_q).max() < 1e-3
        assert np.linalg.norm(qpos[0, 0, o:o + 3] - task.world.data.qpos[o:o + 3]) < 2e-3


def mean_cost(task, expert, steps: int) -> float:
    """The MPC's own step cost on the realized trajectory (goal pose, fingers, object speed, drop)."""
    judge = MPCExpert(cfg=MPCConfig(rollouts=4))
    judge.attach(task)
    g = task.goal
    w = task.world
    costs = []
    for _ in range(steps):
        q = w.hand_target if expert is None else act(expert, task)
        task.step_targets(q)
        qpos, qvel = w.data.qpos[None, None].copy(), w.data.qvel[None, None].copy()
        costs.append(judge.cost(qpos, qvel, np.zeros((1, 1, 16)), g, w.hand_target[None, None])[0])
    return float(np.mean(costs))


def test_mpc_lowers_its_cost_below_holding_still_on_a_toy_setting():
    task = toy_task(seed=4)
    task.reset()
    hold = mean_cost(task, None, 15)
    task.rng = np.random.default_rng(4)
    task.reset()
    mpc = MPCExpert(cfg=MPCConfig(rollouts=8, horizon_steps=2))
    mpc.attach(task, seed=0)
    planned = mean_cost(task, mpc, 15)
    assert planned < 0.9 * hold
    stats = mpc.planning_stats()
    assert stats["calls"] == 15 and stats["plan_ms_p50"] > 0


def test_mpc_is_an_expert_name_and_a_typo_is_refused_before_any_work():
    assert isinstance(load_expert("mpc", "cube_large"), MPCExpert)
    with pytest.raises(ValueError, match="nosuchexpert"):
        check_expert("nosuchexpert")
    with pytest.raises(RuntimeError, match="attach"):
        MPCExpert().act(np.zeros(288), np.zeros(25))


def test_noisy_eval_runs_the_mpc_expert_and_reports_its_planning_cost():
    from teleop_app.evaluation.noisy import NoisyEvalConfig, run_noisy_eval

    cfg = NoisyEvalConfig(expert="mpc", episodes=1, episode_len_s=0.5, workers=1, guidance_strengths=(),
                          references=("expert", "hold"))
    result = run_noisy_eval(cfg, progress=False)
    assert result["references"]["expert"]["expert_plan_ms_median"] > 0
    assert result["references"]["hold"]["expert_plan_ms_median"] is None
    assert all(r["start_redraws"] >= 0 for r in result["episodes"])


def test_the_mpc_expert_is_a_data_source(tmp_path):
    """`dexgen datagen --set source=expert --set expert.expert=mpc`: goal-directed MPC episodes into shards."""
    from controller.data import DatagenConfig, read_shard, run_local
    from controller.data.expert_rollouts import ExpertDataConfig

    cfg = DatagenConfig(job="mpc", source="expert", out_dir=str(tmp_path / "mpc"), objects=("cube_large",),
                        trees_per_object=1, keep_dropped=True,
                        expert=ExpertDataConfig(expert="mpc", rows_per_unit=12, episode_len_s=3.0))
    run_local(cfg, workers=1, show_progress=False)
    arrays, meta = read_shard(next((tmp_path / "mpc").glob("mpc-*.npz")))
    assert meta["stats"]["steps"] == 12 and len(arrays["state"]) > 0
    with pytest.raises(ValueError, match="nosuch"):
        run_local(DatagenConfig(job="bad", source="expert", out_dir=str(tmp_path / "bad"), objects=("cube_large",),
                                expert=ExpertDataConfig(expert="nosuch")), workers=1, show_progress=False)


def noisy_task(seed: int = 0) -> AnygraspTask:
    """The toy setting with the yardstick's action noise (0.05 rad) and its model randomization, no random force."""
    from controller.world.randomization import RandomizationConfig

    cache = GraspCache.load(Path(SHIPPED_GRASP_DIR) / "cube_large.npz")
    cfg = AnygraspConfig(domain_randomization=True, validate_start_s=0.0, episode_len_s=5.0,
                         randomization=RandomizationConfig(random_force_scales=(0.0,)),
                         wrist=WristConfig(orientation="palm_up", moving=False))
    return AnygraspTask(cfg, cache, seed=seed)


def safety_cost(mpc: MPCExpert, plan: np.ndarray, noise: np.ndarray) -> float:
    """Mean over the noise draws of a plan's safety cost (object velocity, slip, grip, drop) from the present state."""
    from controller.world import HAND_Q_LOWER, HAND_Q_UPPER

    current = mpc.task.world.hand_target
    targets = np.clip(current + np.cumsum(plan, axis=0), HAND_Q_LOWER, HAND_Q_UPPER)[None]
    qpos, qvel = mpc.predict(targets, noise)
    terms = mpc.terms(qpos, qvel, np.repeat(targets, len(noise), axis=0), mpc.task.goal, start=mpc.state_now())
    return float(mpc.weighted(terms["safety"]).mean())


def test_plans_scored_under_the_action_noise_are_safer_under_it():
    """Safety terms only: the robust planner (8 draws of the task's own noise, the same for every candidate) picks
    plans with a lower expected drop/slip cost than the planner that sees the mean target, on its own draws and on
    fresh ones."""
    task = noisy_task(seed=0)
    task.reset()
    only_safety = dict(rollouts=8, w_pos=0, w_rot=0, w_hand=0, w_reach=0, w_action=0, w_slip=1.0)
    plain = MPCExpert(cfg=plain_config(**only_safety))
    robust = MPCExpert(cfg=plain_config(noise_draws=8, **only_safety))
    plain.attach(task, seed=1)
    robust.attach(task, seed=1)
    judge = np.random.default_rng(99)
    fresh = np.zeros(2)
    for _ in range(3):
        act(plain, task)
        act(robust, task)
        own = robust.last_noise
        assert own.shape == (8, 2, 16) and np.std(own) == pytest.approx(0.05, rel=0.2)  # the task's std
        assert safety_cost(plain, robust.plan, own) <= safety_cost(plain, plain.plan, own) + 1e-9
        noise = judge.normal(0.0, 0.05, size=(16, 2, 16))
        fresh += [safety_cost(plain, plain.plan, noise), safety_cost(plain, robust.plan, noise)]
        task.step_targets(task.world.hand_target)
    assert fresh[1] < 0.85 * fresh[0]
    # the noise model is the task's: without action noise the robust planner is the plain one
    quiet = toy_task()
    quiet.reset()
    robust.attach(quiet, seed=1)
    act(robust, quiet)
    assert robust.last_noise is None


def test_the_grip_constraint_ranks_a_grip_losing_plan_after_a_grip_keeping_one():
    """Two candidates, holding and opening the hand, the opening one made the cheaper: the plain planner takes it,
    the constrained one (grip floor, fingertip contacts kept) holds."""
    from controller.grasps.hold import CLOSING_DIRECTION

    task = toy_task()
    task.reset()
    h = 2
    hold, opening = np.zeros((h, 16)), np.broadcast_to(-0.1 * CLOSING_DIRECTION, (h, 16)).copy()
    chosen = {}
    for name, extra in {"plain": {}, "floor": {"grip_floor_frac": 0.8}, "contacts": {"keep_contacts": True}}.items():
        mpc = MPCExpert(cfg=plain_config(rollouts=4, horizon_steps=h, **extra))
        mpc.attach(task, seed=0)
        mpc.candidates = lambda current, goal_q: np.stack([hold, opening])
        mpc.robust_cost = lambda terms, plans, k: np.array([10.0, 1.0])  # opening is the cheaper
        targets = act(mpc, task)
        chosen[name] = "hold" if np.allclose(targets, task.world.hand_target) else "opening"
        if name != "plain":
            assert mpc.last_violation == 0.0
    assert chosen == {"plain": "opening", "floor": "hold", "contacts": "hold"}


def test_the_robust_settings_are_mpc_config_overrides():
    from teleop_app.overrides import apply_overrides

    cfg = apply_overrides(MPCConfig(), list(ROBUST_MPC))
    assert (cfg.noise_draws, cfg.plan_timestep_s, cfg.keep_contacts, cfg.grip_floor_frac) == (4, 0.004, True, 0.8)
    assert MPCConfig().noise_draws == 0  # the default plans on the mean target


def test_bench_mpc_times_the_robust_planner_beside_the_plain_one_on_the_same_states():
    from teleop_app.benchmarks import UsageError
    from teleop_app.benchmarks.mpc import Config, run

    r = run(Config(seconds=0.5, rollouts=4, horizon_steps=1, mpc=("noise_draws=3", "plan_timestep_s=0.004"),
                   compare=("noise_draws=0",)))
    assert r["physics_steps_per_plan"] == 4 * 3 * 25 and r["noise_draws"] == 3 and r["plan_timestep_s"] == 0.004
    assert r["compare_plan_cpu_ms_p50"] > 0 and r["plan_cpu_ms_p50"] > 0 and r["plan_over_compare"] > 1.0  # 3 draws of half the steps: ~1.5x
    with pytest.raises(UsageError, match="no_such"):
        run(Config(seconds=0.2, compare=("no_such=1",)))
