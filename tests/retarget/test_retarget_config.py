"""Retarget config files, the scale/wrist calibration behind the bundled Allegro config, and the bench entry point."""

import json

import numpy as np
import pytest

from controller.world import HAND_JOINT_NAMES, KEYPOINT_SITE_NAMES, allegro_hand_mjcf
from retarget import RetargetConfig, Retargeter
from retarget.calibrate import fit_scale_and_wrist
from retarget.config import CONFIG_DIR
from retarget.kinematics import ChainKinematics, load_model
from teleop_app.benchmarks.retarget import measure
from teleop_app.glove.hand_model import HandModel


def test_bundled_config_loads_by_name_and_path():
    by_name = RetargetConfig.load("allegro_right")
    assert by_name.joint_names == HAND_JOINT_NAMES
    assert by_name.keypoint_sites == KEYPOINT_SITE_NAMES
    by_path = RetargetConfig.load(by_name.source_dir + "/allegro_right.json")
    assert by_path == by_name
    with pytest.raises(FileNotFoundError, match="allegro_right"):
        RetargetConfig.load("no_such_robot")


def test_unknown_or_missing_fields_raise():
    d = json.loads((CONFIG_DIR / "allegro_right.json").read_text())
    with pytest.raises(ValueError, match="unknown"):
        RetargetConfig.from_dict({**d, "scael": 1.0})
    with pytest.raises(ValueError, match="lacks"):
        RetargetConfig.from_dict({k: v for k, v in d.items() if k != "scale"})
    with pytest.raises(TypeError):
        RetargetConfig.from_dict({**d, "solver": {"iters": 3}})


def test_frame_rate_fields_read_and_checked():
    d = json.loads((CONFIG_DIR / "allegro_right.json").read_text())
    cfg = RetargetConfig.from_dict(d)
    assert cfg.lowpass_reference_hz == 60.0 and cfg.max_joint_speed_rad_s == 6.28
    bare = RetargetConfig.from_dict({k: v for k, v in d.items() if k not in ("lowpass_reference_hz", "max_joint_speed_rad_s")})
    assert bare.lowpass_reference_hz == 60.0 and bare.max_joint_speed_rad_s is None  # no cap unless configured
    assert RetargetConfig.from_dict({**d, "max_joint_speed_rad_s": None}).max_joint_speed_rad_s is None
    for bad in ({"max_joint_speed_rad_s": 0.0}, {"lowpass_reference_hz": -1.0}):
        with pytest.raises(ValueError):
            RetargetConfig.from_dict({**d, **bad})


def test_model_from_a_file_path(tmp_path):
    (tmp_path / "hand.xml").write_text(allegro_hand_mjcf())
    cfg = RetargetConfig.load("allegro_right").replace(model="hand.xml", source_dir=str(tmp_path))
    rt = Retargeter(cfg)
    assert rt.retarget(np.zeros((21, 3)) + np.linspace(0, 0.1, 21)[:, None]).q.shape == (16,)


def test_scale_and_wrist_are_the_calibration_fit():
    """robot ≈ s·human + c over MCP, PIP, DIP and tip of index/middle/ring of both straight hands."""
    cfg = RetargetConfig.load("allegro_right")
    kin = ChainKinematics(load_model(allegro_hand_mjcf(), False), cfg.base_body, HAND_JOINT_NAMES,
                          KEYPOINT_SITE_NAMES)
    q = np.clip(np.zeros(16), kin.q_lower, kin.q_upper)
    origins = kin.joint_origins(q)  # (16, 3) in joint order
    tips = kin.forward(q)[4:7]
    human = HandModel().forward(np.zeros(20))
    rob, hum = [], []
    for f, mcp in enumerate((5, 9, 13)):
        rob += [origins[4 * f + 1], origins[4 * f + 2], origins[4 * f + 3], tips[f]]
        hum += [human[mcp], human[mcp + 1], human[mcp + 2], human[mcp + 3]]
    scale, wrist = fit_scale_and_wrist(np.array(hum), np.array(rob))
    assert scale == pytest.approx(cfg.scale, abs=0.005)
    np.testing.assert_allclose(wrist, cfg.robot_wrist_m, atol=5e-4)


def test_run_bench_reports_the_figures():
    from teleop_app.glove.synthetic import GloveScript, SyntheticSource

    src = SyntheticSource(GloveScript((("open", 0.3), ("precision_pinch", 0.7))))
    frames = np.stack([f.keypoints for _, f in src.frames(1.0)])
    out = measure(frames, baseline=True, baseline_max_frames=5, warmup_frames=2)
    for key in ("p50_ms", "p99_ms", "hz", "tip_err_mm_median", "n_frames"):
        assert key in out
    assert out["n_frames"] == len(frames) and out["hz"] > 0
    if out.get("baseline") is not None:
        assert out["baseline"]["n_frames"] == 5


def test_bench_gives_frame_i_the_time_i_over_the_rate(monkeypatch):
    """measure() stamps frames as the retargeter node does, so the filter and speed cap run as they do live."""
    seen = []
    original = Retargeter.retarget

    def spy(self, kp, t_s=None):
        seen.append(t_s)
        return original(self, kp, t_s=t_s)

    monkeypatch.setattr(Retargeter, "retarget", spy)
    frames = np.stack([HandModel().forward(np.full(20, 0.1 * i)) for i in range(4)])
    measure([frames, frames[:2]], baseline=False, warmup_frames=0, rate_hz=[30.0, 60.0])
    assert seen == pytest.approx([0.0, 1 / 30, 2 / 30, 3 / 30, 0.0, 1 / 60])
    seen.clear()
    measure(frames, baseline=False, warmup_frames=0)
    assert seen == [None] * 4
