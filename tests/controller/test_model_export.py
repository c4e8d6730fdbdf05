"""A deployable export keeps one set of weights, the normalizer and the manifest hash, and acts like its source."""
import numpy as np

from controller.model import (
    DexGenNetwork,
    Normalizer,
    config_by_name,
    export_checkpoint,
    load_checkpoint,
    load_policy,
    save_checkpoint,
)


def test_export_keeps_ema_weights_only(tmp_path):
    cfg = config_by_name("toy")
    net, ema = DexGenNetwork(cfg), DexGenNetwork(cfg)
    dims = {"state": cfg.state_dim, "keypoint_offsets": cfg.offset_dim, "hand_q_target": 16}
    save_checkpoint(tmp_path / "run", net, Normalizer.identity(dims), ema_network=ema, step=7,
                    data_manifest_hash="abc")
    out = export_checkpoint(tmp_path / "run", tmp_path / "ship")
    assert sorted(p.name for p in out.iterdir()) == ["checkpoint.json", "weights.safetensors"]
    ck = load_checkpoint(out)
    assert ck.step == 7 and ck.data_manifest_hash == "abc" and ck.ema_weights is None
    state = np.zeros(cfg.state_dim, dtype=np.float32)
    a = load_policy(tmp_path / "run", seed=3).act(state)[0]
    b = load_policy(out, seed=3).act(state)[0]
    assert np.allclose(a, b, atol=1e-6)
