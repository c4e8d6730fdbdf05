"""Round trip robot q → human hand (synthetic hand model) → retarget → robot: fingertips come back within 5 mm.

The robot poses are the ones the retargeter makes of the sample glove streams, i.e. poses a human hand can ask for;
the human hand for each is found by `InverseRetargeter` (the hand whose retargeting targets equal the robot's loss
vectors). Uniformly random Allegro poses are not used: many (wide abduction, the thumb's range) have no human hand.
"""
import numpy as np

from teleop_app.benchmarks.round_trip import stream_poses, tip_errors_mm
from teleop_app.glove.replay import load_glove_recording


def test_round_trip_through_the_hand_model_recovers_the_fingertips():
    frames, _, _ = load_glove_recording("cube_rotate_palm_up.dgrec", root="recordings")
    poses = stream_poses([np.stack([f.keypoints for f in frames])], every=60)
    assert len(poses) >= 25
    errors_mm = tip_errors_mm(poses)
    assert np.median(errors_mm) <= 5.0, np.median(errors_mm, axis=0)
