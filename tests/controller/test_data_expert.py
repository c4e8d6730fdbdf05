"""Expert-episode rows: goal-directed motion in the exploration schema, styles, the drop filter, mixed folders."""
import numpy as np
import pytest

from controller.data import DatagenConfig, ShardDataset, build_manifest, read_shard, run_local
from controller.data.expert_rollouts import (
    STYLES,
    ExpertDataConfig,
    RecoverPhases,
    StyleSchedule,
    palm_class,
    styled_targets,
)
from controller.data.shards import FIELDS
from controller.grasps import generate_grasps
from controller.world import PALM_UP_QUAT
from controller.world.transforms import axis_angle_to_quat, quat_multiply


@pytest.fixture(scope="module")
def grasp_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("grasps")
    generate_grasps("cube_large", 16, seed=0).save(d / "cube_large.npz")
    return d


def test_styles_command_what_they_say():
    rng = np.random.default_rng(0)
    current, expert = np.full(16, 0.3), np.full(16, 0.4)
    assert np.allclose(styled_targets("expert", expert, current, rng, 0.05), expert)
    assert np.allclose(styled_targets("hold", expert, current, rng, 0.05), current)
    slow = styled_targets("slow", expert, current, rng, 0.05)
    assert np.all(slow >= current - 1e-12) and np.all(slow <= expert + 1e-12) and np.ptp(slow) == 0
    jit = styled_targets("jitter", expert, current, rng, 0.05)
    assert np.all(np.abs(jit - expert) <= 0.05 + 1e-12) and not np.allclose(jit, expert)
    with pytest.raises(ValueError, match="unknown style"):
        styled_targets("sprint", expert, current, rng, 0.05)


def test_style_schedule_follows_weights_and_holds_segments():
    cfg = ExpertDataConfig(style_weights=(0.0, 0.0, 1.0, 0.0), segment_s=(1.0, 1.0))
    sched = StyleSchedule(cfg, np.random.default_rng(0), 0.1)
    assert {sched.next() for _ in range(50)} == {"hold"}
    cfg = ExpertDataConfig(segment_s=(2.0, 2.0))
    sched = StyleSchedule(cfg, np.random.default_rng(1), 0.1)
    seq = [sched.next() for _ in range(2000)]
    assert set(seq) == set(STYLES) - {"recover"}  # weight 0 by default
    assert all(len(set(seq[i:i + 20])) == 1 for i in range(0, 2000, 20))  # 2 s segments of one style
    with pytest.raises(ValueError, match="style_weights"):
        StyleSchedule(ExpertDataConfig(style_weights=(1.0,) * (len(STYLES) + 1)), np.random.default_rng(0), 0.1)
    with pytest.raises(ValueError, match="style_weights"):
        StyleSchedule(ExpertDataConfig(style_weights=(1.0, -1.0)), np.random.default_rng(0), 0.1)
    # an older job config's four weights: the styles it does not name get weight 0
    sched = StyleSchedule(ExpertDataConfig(style_weights=(0.0, 0.0, 0.0, 1.0)), np.random.default_rng(0), 0.1)
    assert {sched.next() for _ in range(50)} == {"jitter"}


def test_recover_phases_take_turns_within_their_lengths():
    cfg = ExpertDataConfig(recover_noisy_steps=(1, 2), recover_clean_steps=(3, 4))
    phases = RecoverPhases(cfg, np.random.default_rng(0))
    seq = [phases.next() for _ in range(400)]
    runs, start = [], 0
    for i in range(1, len(seq) + 1):
        if i == len(seq) or seq[i] != seq[start]:
            runs.append((seq[start], i - start))
            start = i
    assert not runs[0][0]  # starts with a noisy phase
    assert {n for clean, n in runs[:-1] if not clean} == {1, 2}
    assert {n for clean, n in runs[:-1] if clean} == {3, 4}
    with pytest.raises(ValueError, match="recover_noisy_steps"):
        RecoverPhases(ExpertDataConfig(recover_noisy_steps=(0, 2)), np.random.default_rng(0))
    noisy = styled_targets("recover", np.full(16, 0.4), np.full(16, 0.3), np.random.default_rng(0), 0.05, 0.2)
    assert np.all(np.abs(noisy - 0.4) <= 0.2 + 1e-12) and np.abs(noisy - 0.4).max() > 0.05


def test_recover_rows_are_the_clean_steps_after_noisy_ones(tmp_path, grasp_dir):
    """Only rows whose two executed steps are clean expert steps are written; the noisy steps still move the hand."""
    def run(name, weights):
        cfg = DatagenConfig(job=name, source="expert", out_dir=str(tmp_path / name), objects=("cube_large",),
                            trees_per_object=1, grasp_cache_dir=str(grasp_dir), keep_dropped=True,
                            expert=ExpertDataConfig(rows_per_unit=120, episode_len_s=6.0, style_weights=weights,
                                                    recover_noisy_steps=(1, 2), recover_clean_steps=(3, 5)))
        run_local(cfg, workers=1, show_progress=False)
        arrays, meta = read_shard(next((tmp_path / name).glob(f"{name}-*.npz")))
        return arrays, meta["stats"]

    clean, _ = run("plain", (1, 0, 0, 0, 0))
    rec, stats = run("rec", (0, 0, 0, 0, 1))
    assert stats["steps"] == 120 and stats["recover_noisy_rows"] > 20
    assert len(rec["mode"]) == stats["steps"] - stats["episodes"] - stats["recover_noisy_rows"]
    step = np.arange(len(rec["node_id"]))
    gaps = np.diff(rec["node_id"].astype(np.int64))
    assert np.any((gaps > 1) & (gaps < 100)), "noisy steps leave gaps inside an episode"
    # A kept row's two targets are an expert step apart; the noisy step before a gap moved the hand by far more.
    expert_step = np.abs(np.diff(clean["hand_q_target"], axis=1)).max()
    assert np.abs(np.diff(rec["hand_q_target"], axis=1)).max() <= expert_step + 0.05
    after_gap = step[1:][(gaps > 1) & (gaps < 100)]
    jump = np.abs(rec["state"][after_gap, -72 + 40:-72 + 56] - rec["state"][after_gap, -144 + 40:-144 + 56])
    # every joint moves in a noisy step; a clean expert step moves the joints far from their goal (both are limited
    # to the task's 0.1 rad per step, so the mean over joints tells them apart, not the maximum)
    assert jump.mean() > np.abs(np.diff(clean["hand_q_target"], axis=1)).mean()


def test_palm_class():
    assert palm_class(PALM_UP_QUAT) == 0
    assert palm_class(quat_multiply(axis_angle_to_quat([1, 0, 0], np.pi), PALM_UP_QUAT)) == 2
    assert palm_class(quat_multiply(axis_angle_to_quat([1, 0, 0], np.pi / 2), PALM_UP_QUAT)) == 1


def test_expert_datagen_writes_goal_directed_rows_that_train_reads(tmp_path, grasp_dir):
    cfg = DatagenConfig(job="expert", source="expert", out_dir=str(tmp_path / "exp"), objects=("cube_large",),
                        trees_per_object=2, grasp_cache_dir=str(grasp_dir), keep_dropped=True,
                        expert=ExpertDataConfig(rows_per_unit=60, episode_len_s=3.0, style_weights=(1, 0, 0, 0)))
    summary = run_local(cfg, workers=1, show_progress=False)
    assert summary["units"] == 2 and summary["dataset_shards"] == 2
    files = sorted((tmp_path / "exp").glob("expert-*.npz"))
    arrays, meta = read_shard(files[0])
    assert meta["source"] == "expert" and meta["stats"]["steps"] == 60
    assert set(arrays) == set(FIELDS)
    n = len(arrays["mode"])
    assert 0 < n <= 60
    # Consecutive rows of an episode: the state of row t+1 is the history one step on, and its first offset is
    # the difference of consecutive offsets of row t (x_{t+2} − x_{t+1}), i.e. rows chain like a trajectory.
    kp_now = arrays["state"][:, -72:-48]
    same_ep = np.flatnonzero(np.diff(arrays["node_id"]) == 1)
    assert len(same_ep) > 10
    t = same_ep[0]
    assert np.allclose(arrays["state"][t + 1, :-72], arrays["state"][t, 72:])
    step2 = arrays["keypoint_offsets"][t, 1] - arrays["keypoint_offsets"][t, 0]
    assert np.allclose(step2, arrays["keypoint_offsets"][t + 1, 0], atol=1e-6)
    # the executed target of step t is the newest target in the state of t+1
    assert np.allclose(arrays["hand_q_target"][t, 0], arrays["state"][t + 1, -72 + 40:-72 + 56], atol=1e-6)
    # the expert moves: targets change between steps (hold-only rows would not)
    assert np.abs(np.diff(arrays["hand_q_target"][:, 0], axis=0)).max() > 1e-3
    assert np.all(np.isfinite(kp_now))


def test_drop_filter_flags_the_last_two_seconds(tmp_path, grasp_dir):
    from controller.data.expert_rollouts import ExpertRecorder

    rec = ExpertRecorder("cube_large", ExpertDataConfig(drop_filter_steps=5), str(grasp_dir))
    n = 12
    hist, kp = np.zeros((n + 1, 288)), np.zeros((n + 1, 8, 3))
    tgt, wrist, obj = np.zeros((n, 16)), np.tile(np.r_[0, 0, 0, PALM_UP_QUAT], (n, 1)), np.zeros((n, 7))
    rows = rec.episode_rows(hist, kp, tgt, wrist, obj, True, 0, 0, 1, 0)
    # states n−4..n are flagged; a row touches states t..t+2, so rows from t = n−6 on are flagged
    assert rows["drop_flag"].tolist() == [0] * (n - 1 - 5) + [1] * 5
    kept = rec.episode_rows(hist, kp, tgt, wrist, obj, False, 0, 0, 1, 0)
    assert kept["drop_flag"].sum() == 0


def test_loader_reads_several_folders_as_one(tmp_path):
    from controller.data.shards import shard_name, write_shard
    from controller.model.distributed import manifest_hash
    from helpers import fake_rows

    for name, n, off in (("a", 30, 0), ("b", 20, 1000)):
        (tmp_path / name).mkdir()
        write_shard(tmp_path / name / shard_name(name, 0, 0), fake_rows(n, off), {})
        build_manifest(tmp_path / name, name)
    both = ShardDataset(f"{tmp_path / 'a'},{tmp_path / 'b'}", batch_size=8, shuffle=False)
    ids = [int(x) for b in both for x in b["state"][:, 0]]
    assert len(ids) == 50 and max(ids) >= 1000
    assert manifest_hash(f"{tmp_path / 'a'},{tmp_path / 'b'}") != manifest_hash(tmp_path / "a")
    with pytest.raises(ValueError):
        ShardDataset(",", batch_size=8)


@pytest.mark.parametrize("keep_dropped", [False, True])
def test_refilter_gives_the_rows_a_run_with_the_larger_drop_filter_gives(tmp_path, grasp_dir, keep_dropped):
    """`dexgen datagen --refilter`: the same episodes under a larger drop_filter_steps, without simulating again."""
    import argparse

    from controller.data.refilter import refilter_expert_dataset
    from controller.data.shards import DataFormatError, load_manifest
    from teleop_app.commands import datagen as datagen_cmd

    def job(name, steps):
        return DatagenConfig(job="expert", source="expert", out_dir=str(tmp_path / name), objects=("cube_large",),
                             trees_per_object=2, grasp_cache_dir=str(grasp_dir), keep_dropped=keep_dropped,
                             expert=ExpertDataConfig(rows_per_unit=200, episode_len_s=10.0, drop_filter_steps=steps,
                                                     style_weights=(1, 0, 0, 0)))

    run_local(job("f5", 5), workers=1, show_progress=False)
    run_local(job("f15", 15), workers=1, show_progress=False)
    parser = argparse.ArgumentParser()
    datagen_cmd.add_arguments(parser)
    args = parser.parse_args(["--refilter", str(tmp_path / "f5"), "--out", str(tmp_path / "re15"),
                              "--set", "expert.drop_filter_steps=15"])
    assert datagen_cmd.main(args) == 0
    want, got = load_manifest(tmp_path / "f15"), load_manifest(tmp_path / "re15")
    assert got[0]["totals"] == want[0]["totals"] and got[0]["config"]["expert"]["drop_filter_steps"] == 15
    assert got[0]["config"]["refiltered_from"]["drop_filter_steps"] == 5
    dropped = 0
    for a, b in zip(want[1], got[1], strict=True):
        ra, _ = read_shard(a.path)
        assert a.path.name == b.path.name
        rb, mb = read_shard(b.path)
        for k in FIELDS:
            assert np.array_equal(ra[k], rb[k]), k
        dropped += mb["stats"]["drops"]
    assert dropped > 0  # the tiny job has drops, so the filter had something to do
    assert want[0]["totals"]["rows"] < load_manifest(tmp_path / "f5")[0]["totals"]["rows"] or keep_dropped

    with pytest.raises(DataFormatError, match="only a larger value"):
        refilter_expert_dataset(tmp_path / "f15", tmp_path / "re5", 5)
    with pytest.raises(FileExistsError):
        refilter_expert_dataset(tmp_path / "f5", tmp_path / "re15", 15)
    with pytest.raises(DataFormatError, match="no job config"):
        refilter_expert_dataset(tmp_path / "nothing", tmp_path / "x", 15)


def test_refilter_refuses_recover_episodes(tmp_path):
    """Their noisy steps leave gaps inside episodes, so refiltering could not tell where an episode ended."""
    from controller.data.refilter import refilter_expert_dataset
    from controller.data.shards import JOB_CONFIG_NAME, DataFormatError, write_json

    (tmp_path / "src").mkdir()
    write_json(tmp_path / "src" / JOB_CONFIG_NAME, {"source": "expert", "expert": {
        "drop_filter_steps": 20, "style_weights": [0.5, 0.1, 0.1, 0.1, 0.2]}})
    with pytest.raises(DataFormatError, match="recover"):
        refilter_expert_dataset(tmp_path / "src", tmp_path / "dst", 50)
    assert not (tmp_path / "dst").exists()
