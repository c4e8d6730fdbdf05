"""controller.model.guidance: one settings object whose default is the README headline setting, its checks, the live
switch of the command target, and the checkpoint checked before anything runs."""
import dataclasses
import json

import pytest

from controller.model import GuidanceSettings, check_settings_and_checkpoint
from controller.model.guidance import check_settings
from helpers import save_toy_checkpoint


def test_the_default_is_the_readme_headline_setting():
    """"DexGen, chosen target, α = 0.2" (README, docs/dexgen-diagnostics.md): the inverse-dynamics motion of the
    command low-passed at 0.8, plus 0.75 of the grasp's squeeze, 10 DDIM steps, fp32, the shipped checkpoint."""
    s = GuidanceSettings()
    assert (s.command_motion, s.command_filter, s.command_squeeze, s.guidance_strength) == \
        ("inverse_dynamics", 0.8, 0.75, 0.2)
    assert (s.ddim_steps, s.precision, s.checkpoint, s.mode) == (10, "fp32", "", "default")
    assert (s.guidance_schedule, s.guidance_norm, s.command_horizon) == ("variance", "none", 0)
    assert not (s.command_step_limit_rad or s.command_max_offset_m or s.command_max_intent_m)
    assert s.command_reference == "keypoints"
    check_settings_and_checkpoint(s)  # the shipped checkpoint is there
    assert json.loads(json.dumps(s.to_dict())) == dataclasses.asdict(s)  # plain JSON, as actions carry it


@pytest.mark.parametrize("bad, name", [
    (dict(command_motion="joints"), "command_motion"),
    (dict(command_motion="fk"), "command_squeeze"),  # the FK offset carries the squeeze already
    (dict(command_filter=1.0), "command_filter"),
    (dict(command_step_limit_rad=-0.1), "command_step_limit_rad"),
    (dict(command_reference="targets"), "command_reference"),  # an FK-offset switch
    (dict(precision="int8"), "int8"),  # no gradients for the inverse-dynamics motion
    (dict(mode="fast"), "mode"),
    (dict(guidance_strength=-1.0), "guidance_strength"),
    (dict(guidance_norm="l1"), "norm"),
    (dict(command_horizon=-1), "command_horizon"),
])
def test_a_bad_setting_is_refused_by_name(bad, name):
    with pytest.raises(ValueError, match=name):
        check_settings(dataclasses.replace(GuidanceSettings(), **bad))


def test_the_command_target_switch_keeps_the_settings_valid():
    s = GuidanceSettings()
    fk = s.with_command_target("fk")
    assert (fk.command_motion, fk.command_squeeze, fk.command_filter) == ("fk", 0.0, 0.8)
    check_settings(fk)
    shaped = dataclasses.replace(fk, command_reference="targets", command_max_intent_m=0.01)
    back = shaped.with_command_target("inverse_dynamics")
    assert (back.command_motion, back.command_squeeze, back.command_reference, back.command_max_intent_m) == \
        ("inverse_dynamics", 0.75, "keypoints", 0.0)
    check_settings(back)
    assert s.with_command_target("inverse_dynamics") is s
    with pytest.raises(ValueError, match="command_motion"):
        s.with_command_target("joints")


def test_the_checkpoint_is_checked_before_anything_loads(tmp_path):
    with pytest.raises(ValueError, match="no checkpoint.json"):
        check_settings_and_checkpoint(GuidanceSettings(checkpoint=str(tmp_path / "none")))
    ckpt = save_toy_checkpoint(tmp_path / "ckpt")
    check_settings_and_checkpoint(GuidanceSettings(checkpoint=str(ckpt), command_horizon=2))
    with pytest.raises(ValueError, match="horizon"):  # the toy checkpoint predicts T = 2 steps
        check_settings_and_checkpoint(GuidanceSettings(checkpoint=str(ckpt), command_horizon=3))
    meta = json.loads((ckpt / "checkpoint.json").read_text())
    (ckpt / meta["files"]["weights"]).unlink()
    with pytest.raises(ValueError, match="weights"):
        check_settings_and_checkpoint(GuidanceSettings(checkpoint=str(ckpt)))
