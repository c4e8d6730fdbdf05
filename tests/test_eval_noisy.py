"""The noisy-expert evaluation runs raw and assisted episodes with shared seeds and reports durations and a ratio."""
import numpy as np

from controller.evaluation import NoisyEvalConfig, run_noisy_eval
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
