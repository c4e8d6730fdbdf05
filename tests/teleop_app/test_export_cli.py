"""`dexgen export`: a training checkpoint becomes a deployable one (no optimizer state); a bad source is exit 2."""
import json

from controller.model import load_checkpoint
from controller.model.checkpoint import DEFAULT_CHECKPOINT_DIR
from teleop_app.cli import main


def test_export_round_trips_the_shipped_checkpoint(tmp_path, capsys):
    dst = tmp_path / "exported"
    assert main(["export", str(DEFAULT_CHECKPOINT_DIR), str(dst), "--note", "test copy"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["exported"] == str(dst)
    src, out = load_checkpoint(DEFAULT_CHECKPOINT_DIR), load_checkpoint(dst)
    assert out.step == src.step and out.data_manifest_hash == src.data_manifest_hash
    assert out.meta["extra"]["data"] == "test copy"
    assert sorted(p.name for p in dst.iterdir()) == ["checkpoint.json", "weights.safetensors"]


def test_export_of_a_missing_folder_is_a_clear_error(tmp_path, capsys):
    assert main(["export", str(tmp_path / "nothing"), str(tmp_path / "out")]) == 2
    assert "no checkpoint.json" in capsys.readouterr().err
