"""The app and the evaluation are one controller (issue 27): the states and commands an `eval noisy` trial saw, fed
to the guidance node on a MemoryBus, give the very actions the trial applied, at the evaluations' default settings
(filter, inverse-dynamics motion, squeeze) and with the FK-offset shaping switches on."""
import dataclasses

import numpy as np
import pytest

from controller.experts.anygrasp_env import AnygraspTask
from controller.experts.loading import grasp_cache, task_config
from controller.grasps import generate_grasps
from controller.model import GuidanceSettings
from helpers import save_toy_checkpoint
from teleop_app.bus import MemoryBus, keys
from teleop_app.evaluation.anygrasp_trial import RolloutSettings, rollout_policy, run_trial
from teleop_app.evaluation.suboptimal import NoisyExpert, PlainExpert
from teleop_app.nodes.guidance import GuidanceNode, GuidanceNodeConfig
from teleop_app.nodes.robot import world_state_fields

SEED = 3
ALPHA = 0.2
STEPS = 12


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    import torch

    root = tmp_path_factory.mktemp("one-controller")
    torch.manual_seed(0)
    save_toy_checkpoint(root / "ckpt")
    generate_grasps("cube_large", 12, seed=0).save(root / "grasps" / "cube_large.npz")
    return root


class Recorded:
    """The trial's stream: at each control step the robot state and the command (as the robot node and the
    retargeter would publish them), and the joint targets the trial applied."""

    def __init__(self, task, expert):
        self.task, self.expert = task, expert
        self.states, self.commands, self.applied = [], [], []
        step = task.step_targets

        def step_targets(q):
            self.applied.append(np.array(q, dtype=float))
            return step(q)

        task.step_targets = step_targets

    def act(self, obs, goal, current):  # the expert's command, with the state it was given in
        self.states.append({k: np.copy(v) if isinstance(v, np.ndarray) else v
                            for k, v in world_state_fields(self.task.world).items()})
        command = np.array(self.expert.act(obs, goal, current), dtype=float)
        self.commands.append(command)
        return command


def evaluation_stream(assets, guidance: GuidanceSettings) -> Recorded:
    """One `eval noisy`-style trial (noisy scripted expert, no domain randomization) through run_trial."""
    from controller.experts.loading import load_expert

    settings = RolloutSettings(guidance=guidance, grasp_cache_dir=str(assets / "grasps"))
    task = AnygraspTask(task_config("cube_large", 60.0, False, "palm_up", SEED),
                        grasp_cache("cube_large", assets / "grasps", SEED), seed=SEED)
    expert = load_expert("scripted", "cube_large")
    noisy = NoisyExpert(expert, 0.3, np.random.default_rng([SEED, 7]))
    rec = Recorded(task, noisy)
    policy = rollout_policy(settings, SEED)
    policy.reseed(SEED)
    run_trial(task, rec, policy, ALPHA, settings, max_steps=STEPS)
    return rec


def app_actions(guidance: GuidanceSettings, rec: Recorded, live: dict | None = None,
                evaluated: GuidanceSettings | None = None) -> list[np.ndarray]:
    """The recorded stream through the guidance node's own tick on a MemoryBus; `live` is app_config's `extra`
    (the console's command target and filter). Every action says it was made with `evaluated` (default:
    `guidance`) at α, the settings the evaluation ran."""
    evaluated = dataclasses.replace(evaluated or guidance, guidance_strength=ALPHA).to_dict()
    bus = MemoryBus()
    node = GuidanceNode(GuidanceNodeConfig(guidance=dataclasses.replace(guidance, guidance_strength=1.0), seed=SEED),
                        bus)
    node.policy.reseed(SEED)
    node.reset_history()
    bus.put(keys.APP_CONFIG, {"assist": True, "guidance_strength": ALPHA, "ddim_steps": guidance.ddim_steps,
                              "mode": guidance.mode, "estop": False, "extra": dict(live or {})})
    out = []
    for k, (state, command) in enumerate(zip(rec.states, rec.commands)):
        bus.put(keys.ROBOT_STATE, state)
        bus.put(keys.TELEOP_COMMAND, {"seq": k, "glove_seq": k, "hand_q_target": command})
        action = node.tick()
        assert action is not None, node.status
        assert action["guidance"] == evaluated
        out.append(action["hand_q_target"])
    return out


@pytest.mark.parametrize("name, guidance, live", [
    # The evaluations' (and the app's) default: the inverse-dynamics motion of the low-passed command + squeeze.
    ("default", GuidanceSettings(ddim_steps=3), None),
    # The FK offset with every shaping switch on: filter, step limit, reference, both clips.
    ("fk-shaped", GuidanceSettings(ddim_steps=3, command_motion="fk", command_squeeze=0.0, command_filter=0.5,
                                   command_step_limit_rad=0.1, command_reference="targets",
                                   command_max_intent_m=0.01, command_max_offset_m=0.02), None),
])
def test_the_guidance_node_gives_the_evaluations_actions_on_the_same_stream(assets, name, guidance, live):
    guidance = dataclasses.replace(guidance, checkpoint=str(assets / "ckpt"))
    rec = evaluation_stream(assets, guidance)
    assert len(rec.applied) == STEPS == len(rec.commands)
    # the shaping matters here: the applied targets are not the raw commands
    assert max(np.abs(a - c).max() for a, c in zip(rec.applied, rec.commands)) > 1e-3
    got = app_actions(guidance, rec, live)
    for k, (a, b) in enumerate(zip(got, rec.applied)):
        np.testing.assert_array_equal(a, b, err_msg=f"{name}: step {k} differs")


def test_the_consoles_live_switch_puts_the_evaluated_target_in_force(assets):
    """A node configured with the paper's FK offset, switched live by the console (app_config's extra) to the
    inverse-dynamics target and filter 0.8, acts as the evaluation does at its defaults."""
    guidance = GuidanceSettings(ddim_steps=3, checkpoint=str(assets / "ckpt"))
    rec = evaluation_stream(assets, guidance)
    fk = dataclasses.replace(guidance, command_motion="fk", command_squeeze=0.0, command_filter=0.0)
    got = app_actions(fk, rec, live={"command_motion": "inverse_dynamics", "command_filter": 0.8}, evaluated=guidance)
    for a, b in zip(got, rec.applied):
        np.testing.assert_array_equal(a, b)


def test_a_plain_expert_stream_is_the_same_without_noise(assets):
    """Also with a clean expert (commands that persist): the filter's start, the targets the hand holds."""
    from controller.experts.loading import load_expert

    guidance = GuidanceSettings(ddim_steps=3, checkpoint=str(assets / "ckpt"))
    settings = RolloutSettings(guidance=guidance)
    task = AnygraspTask(task_config("cube_large", 60.0, False, "palm_up", SEED + 1),
                        grasp_cache("cube_large", assets / "grasps", SEED + 1), seed=SEED + 1)
    rec = Recorded(task, PlainExpert(load_expert("scripted", "cube_large")))
    policy = rollout_policy(settings, SEED)
    run_trial(task, rec, policy, ALPHA, settings, max_steps=6)
    for a, b in zip(app_actions(guidance, rec), rec.applied):
        np.testing.assert_array_equal(a, b)
