"""Round trip robot q → human hand (synthetic hand model) → retarget → robot: fingertips come back within 5 mm.

The robot poses are the ones the retargeter makes of the sample glove streams, i.e. poses a human hand can ask for;
the human hand for each is found by `InverseRetargeter` (the hand whose retargeting targets equal the robot's loss
vectors). Uniformly random Allegro poses are not used: many (wide abduction, the thumb's range) have no human hand.
"""
import numpy as np

from controller.world import HandKinematics
from retarget import RetargetConfig, Retargeter
from teleop_app.eval_tasks.operator import InverseConfig, InverseRetargeter
from teleop_app.glove.replay import load_glove_recording


def test_round_trip_through_the_hand_model_recovers_the_fingertips():
    cfg = RetargetConfig.load("allegro_right").replace(lowpass_alpha=1.0)
    frames, _, _ = load_glove_recording("cube_rotate_palm_up.dgrec", root="recordings")
    rt = Retargeter(cfg)
    poses = [rt.retarget(np.asarray(f.keypoints)).q.copy() for f in frames][::60]
    assert len(poses) >= 25
    inv, fk = InverseRetargeter(cfg=InverseConfig(feedback_rounds=0)), HandKinematics()
    errors = []
    for q in poses:
        kp_human = inv.hand.forward(inv.solve(q))
        rt = Retargeter(cfg)
        for _ in range(10):  # a held hand: a few frames for the warm-started solve to settle
            res = rt.retarget(kp_human)
        errors.append(np.linalg.norm(res.robot_keypoints[4:] - fk.keypoints(q)[4:], axis=1))
    errors_mm = 1000 * np.array(errors)
    assert np.median(errors_mm) <= 5.0, np.median(errors_mm, axis=0)
