"""The noisy-expert evaluation runs raw and assisted episodes with shared seeds and reports durations and a ratio."""
import numpy as np

import pytest

from controller.evaluation import NoisyEvalConfig, run_noisy_eval
from controller.evaluation.noisy import ratio_ci
from controller.grasps import generate_grasps
from controller.model import DexGenNetwork, Normalizer, config_by_name, save_checkpoint


def test_noisy_eval_small(tmp_path):
    cfg_m = config_by_name("toy")
    dims = {"state": cfg_m.state_dim, "keypoint_offsets": cfg_m.offset_dim, "hand_q_target": 16}
    save_checkpoint(tmp_path / "ckpt", DexGenNetwork(cfg_m), Normalizer.identity(dims))
    generate_grasps("cube_large", 12, seed=0).save(tmp_path / "grasps" / "cube_large.npz")
    cfg = NoisyEvalConfig(episodes=2, episode_len_s=1.0, workers=1, guidance_strengths=(0.05,),
                          checkpoint=str(tmp_path / "ckpt"), grasp_cache_dir=str(tmp_path / "grasps"), ddim_steps=4)
    result = run_noisy_eval(cfg, progress=False)
    assert len(result["episodes"]) == 4
    assert 0 < result["raw_duration_s"] <= 1.0 + 1e-9
    assert 0 < result["assisted_duration_s"] <= 1.0 + 1e-9
    assert np.isclose(result["ratio"], result["assisted_duration_s"] / result["raw_duration_s"])
    assisted = [r for r in result["episodes"] if r["alpha"] is not None]
    assert all(r["correction_m"] >= 0 for r in assisted)
    lo, hi = result["per_alpha"]["0.05"]["ratio_ci95"]
    assert lo <= result["ratio"] * (1 + 1e-9) and hi >= result["ratio"] * (1 - 1e-9)


def test_ratio_ci_brackets_the_ratio_and_narrows_with_episodes():
    rng = np.random.default_rng(1)
    raw = rng.exponential(3.0, size=400)
    assisted = raw * 3.0 + rng.exponential(1.0, size=400)
    lo20, hi20 = ratio_ci(assisted[:20], raw[:20])
    lo400, hi400 = ratio_ci(assisted, raw)
    assert lo400 < assisted.mean() / raw.mean() < hi400
    assert hi400 - lo400 < hi20 - lo20
    with pytest.raises(ValueError):
        ratio_ci(assisted[:5], raw[:6])
