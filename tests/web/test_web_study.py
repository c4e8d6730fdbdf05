"""A study run from the console page against the real robot node (mocap wrist, in this process): a task sets its
scene, the α field ends equal to the value in force, the labels sit on their ghosts, the keyboard e-stop, and a
scripted 3-trial study whose summary has the right objects and time-to-fall (issue 15)."""
import csv
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import BROWSER_VIEWPORT as VIEWPORT
from helpers import CHROMIUM, wait_for  # noqa: E402 (shared browser settings)
from helpers import CHROMIUM_ARGS as ARGS
from teleop_app.bus import Bus, find_free_base_port, keys

if not Path(CHROMIUM).exists():
    pytest.skip(f"{CHROMIUM} is not installed (make browser-deps)", allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install -e '.[dev]')")

from controller.grasps import GraspGenConfig, generate_grasps  # noqa: E402
from controller.world import DEFAULT_HAND_Q, HandKinematics, WorldConfig  # noqa: E402
from teleop_app.nodes.console import ConsoleNode, ConsoleNodeConfig  # noqa: E402
from teleop_app.nodes.robot import RobotNode, RobotNodeConfig  # noqa: E402
from teleop_app.recording import DEFAULT_RECORDINGS_ROOT  # noqa: E402
from teleop_app.tasks.scenes import TaskScenesConfig  # noqa: E402
from teleop_app.topology import NODE_TABLE, TopologyConfig  # noqa: E402
from teleop_app.trials import Study, StudyConfig, export_csv, format_table, read_log, summarize  # noqa: E402
from web.scene import GHOST_GUIDED, GHOST_TARGET, GHOST_TELEOP  # noqa: E402
from web.viser_private import widget_dom_id  # noqa: E402

TASKS = ["reorient_small_up", "reorient_small_down", "regrasp_ball"]
EPISODE_S = 3.0


class Hand:
    """The operator's stand-in: publishes nothing (the robot holds) or an open hand at the robot's wrist pose."""

    def __init__(self, bus: Bus) -> None:
        self.teleop = bus.publisher(keys.TELEOP_COMMAND)
        self.state = bus.latest(keys.ROBOT_STATE)
        self.kin = HandKinematics()
        self.opening = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.02):
            s = self.state.get(0.5)
            if not self.opening.is_set() or s is None:
                continue
            self.teleop.publish(glove_seq=0, hand_q_target=DEFAULT_HAND_Q, keypoints=self.kin.keypoints(DEFAULT_HAND_Q),
                                wrist_pos=s["hand_base_pos"], wrist_quat=s["hand_base_quat"])

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    root = tmp_path_factory.mktemp("grasps")
    for name in ("cube_small", "ball"):  # unfiltered, to keep set-up quick
        generate_grasps(name, 300, GraspGenConfig(heuristic_fraction=0.1), seed=0, progress=False).save(
            root / f"{name}.npz")
    scenes = TaskScenesConfig(grasp_cache_dir=str(root), app_cache_dir=str(root / "app"))
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    buses = {n: Bus(topo.bus_for(n), node=n) for n in ("robot", "console", "driver")}
    robot = RobotNode(RobotNodeConfig(world=WorldConfig(with_arm=False, object_name="cube_large"), scenes=scenes,
                                      heartbeat_hz=1.0), buses["robot"])
    for task in TASKS:
        assert robot.scenes.wait(task, 60.0)
    study = Study.create(tmp_path_factory.mktemp("studies") / "pilot", StudyConfig(
        name="pilot", tasks=list(TASKS), participants=["P01"], blinded=False, episode_length_s=EPISODE_S))
    recordings = tmp_path_factory.mktemp("recordings")
    (recordings / "cube.dgrec").write_bytes((DEFAULT_RECORDINGS_ROOT / "cube_rotate_palm_up.dgrec").read_bytes())
    (recordings / "scene.dgrec").write_bytes((DEFAULT_RECORDINGS_ROOT / "cube_reorient_palm_up.dgrec").read_bytes())
    console = ConsoleNode(ConsoleNodeConfig(port=0, state_file="", adopt_wait_s=0.1, render_hz=20.0, render_min_hz=20.0, with_arm=False,
                                            study=str(study.dir), recordings_root=str(recordings)), buses["console"])
    hand = Hand(buses["driver"])
    threads = [threading.Thread(target=n.run, daemon=True) for n in (robot, console)]
    for t in threads:
        t.start()
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
        page = browser.new_page(viewport=VIEWPORT)
        page.goto(console.url)
        page.wait_for_selector("#dexgen-assist-banner", timeout=180000)  # SwiftShader on a shared, loaded CPU
        try:
            yield robot, console, hand, page, study, buses["driver"]
        finally:
            browser.close()
            hand.close()
            robot.stop()
            console.stop()
            for t in threads:
                t.join(10)
            console.close()
            for b in buses.values():
                b.close()


def choose(page, label: str, option: str) -> None:
    """Pick an option of a Viser dropdown (a Mantine Select) as a user does."""
    page.get_by_label(label, exact=True).click(timeout=60000)
    page.get_by_role("option", name=option, exact=True).click(timeout=60000)


def state_of(robot_or_console):
    return robot_or_console.bus.last_received(keys.ROBOT_STATE, 0.5)


def test_choosing_a_task_in_the_page_sets_object_palm_and_target_ghost(rig):
    robot, console, _, page, _, _ = rig
    choose(page, "Task", "reorient_small_down")
    s = wait_for(lambda: (st := state_of(console)) is not None and (st.get("scene") or {}).get("task")
                 == "reorient_small_down" and st, 20.0)
    assert s, "the robot never set up the task chosen in the page"
    assert s["object_name"] == "cube_small" and s["scene"]["wrist"] == "palm_down"
    assert console.app.panel.settings.object_name == "cube_small"  # the Object picker follows the task
    scene = console.app.scene
    # The console rebuilds its scene for the new object on its own thread: look once that is done.
    assert wait_for(lambda: console.app.object_name == "cube_small", 20.0)
    time.sleep(0.5)
    assert wait_for(lambda: scene.has_ghost(GHOST_TARGET) and scene.ghost_visible(GHOST_TARGET), 10.0), \
        "no target-grasp ghost"
    # Each label hangs from its own ghost hand on a leader line (it starts on the ghost's geometry), and sits near it.
    for ghost, label in ((GHOST_TELEOP, "labels/teleop"), (GHOST_GUIDED, "labels/guided")):
        start = np.asarray(scene.nodes[f"{label}_leader"].points)[0, 0]
        data_of = ghost if scene.ghost_visible(ghost) else "robot"
        geoms = scene.ghost_geom_positions(ghost, posed_as=data_of)
        assert np.min(np.linalg.norm(geoms - start, axis=1)) < 0.01, f"{label}'s leader does not start on its hand"
        assert np.linalg.norm(np.asarray(scene.nodes[label].position) - start) < 0.12, f"{label} floats away"


def guidance_box(page):
    """The α box (committed on Enter or blur, issue 25.3)."""
    return page.locator("form:has(#dexgen-alpha-in-force) input").first


def test_alpha_typed_quickly_is_in_force_only_as_typed(rig):
    _, console, _, page, _, _ = rig
    box = guidance_box(page)
    box.click()
    box.press("Control+a")
    box.press_sequentially("50", delay=30)  # over the range ...
    box.press("Control+a")
    box.press_sequentially("0.05", delay=30)  # ... and at once the value meant, then Enter
    box.press("Enter")
    assert wait_for(lambda: console.app.panel.settings.guidance_strength == 0.05, 15.0), \
        f"α in force {console.app.panel.settings.guidance_strength}, field shows {box.input_value()!r}"
    time.sleep(console.app.panel.cfg.settle_s + 0.5)
    assert box.input_value() == "0.05"
    box.press("Control+a")
    box.press_sequentially("99", delay=30)
    box.press("Tab")  # leaving the box commits it: clamped, and the page says so
    assert wait_for(lambda: console.app.panel.settings.guidance_strength == 10.0, 15.0)
    page.get_by_text("clamped to 10").first.wait_for(timeout=15000)
    assert wait_for(lambda: page.locator("#dexgen-alpha-in-force").get_attribute("data-alpha") == "10", 15.0)
    box.click()
    box.press("Control+a")
    box.press_sequentially("0.05", delay=30)
    box.press("Tab")
    assert wait_for(lambda: console.app.panel.settings.guidance_strength == 0.05 and box.input_value() == "0.05", 15.0)


def test_a_scripted_three_trial_study_from_the_page(rig, tmp_path):
    robot, console, hand, page, study, _ = rig
    started = []
    # Trial 1: cube, palm up, assist on (no controller runs here, so the robot holds): held to the end (TTF 1.0).
    # Trial 2: cube, palm down, raw teleop, the operator opens the hand: the cube drops (TTF < 1).
    # Trial 3: ball, palm up, the operator holds still: held to the end.
    for task, label, drop in (("reorient_small_up", "teleop+dexgen", False), ("reorient_small_down", "teleop", True),
                              ("regrasp_ball", "teleop", False)):
        choose(page, "Trial task", task)
        choose(page, "Condition", label)
        page.get_by_role("button", name="Start trial").dispatch_event("click")
        assert wait_for(lambda: console.trials.running, 15.0), console.trial_panel.message
        started.append(console.trials.status().trial_id)
        if drop:
            time.sleep(0.8)  # past the reset hold: commands apply again
            hand.opening.set()
        assert wait_for(lambda: not console.trials.running, 3 * EPISODE_S + 10.0), "the trial never ended"
        hand.opening.clear()
        # The row is written once the trial's recording is closed, a moment after the trial stops running.
        assert wait_for(lambda: any(t["trial_id"] == started[-1] for t in read_log(study.log_path).trials), 10.0)
    rows = {t["trial_id"]: t for t in read_log(study.log_path).trials}
    assert set(started) <= set(rows), (started, [(t["trial_id"], t["task"], t["end_reason"]) for t in rows.values()])
    got = [rows[tid] for tid in started]
    assert [r["object_name"] for r in got] == ["cube_small", "cube_small", "ball"]
    assert [r["simulated"]["task"] for r in got] == [t for t in ("reorient_small_up", "reorient_small_down",
                                                                   "regrasp_ball")]
    assert all(r["grasped"] for r in got)
    assert got[0]["ttf_norm"] == 1.0 and got[0]["end_reason"] == "timeout"
    assert got[1]["fell"] and got[1]["end_reason"] == "fall" and 0.0 < got[1]["ttf_norm"] < 1.0
    assert got[1]["time_to_fall_s"] < EPISODE_S
    assert got[2]["ttf_norm"] == 1.0
    summary = summarize(study)
    assert summary.cell("reorient_small_up", "teleop+dexgen").ttf_norm_mean == 1.0
    assert summary.cell("reorient_small_down", "teleop").ttf_norm_mean == pytest.approx(got[1]["ttf_norm"])
    assert summary.cell("regrasp_ball", "teleop").n == 1
    assert "reorient_small_down" in format_table(summary)
    out = tmp_path / "trials.csv"
    export_csv(study.dir, out)
    objects = {r["trial_id"]: r["object_name"] for r in csv.DictReader(open(out))}
    assert [objects[t] for t in started] == ["cube_small", "cube_small", "ball"]


def test_space_engages_the_e_stop_and_the_button_releases_it(rig):
    robot, console, _, page, _, _ = rig
    page.get_by_text("Space").first.wait_for(timeout=10000)  # the shortcuts are listed on the page
    page.evaluate("document.activeElement && document.activeElement.blur()")
    page.keyboard.press("Space")
    assert wait_for(lambda: console.app.panel.settings.estop, 5.0), "Space did not engage the e-stop"
    assert wait_for(lambda: robot.command_source == "estop", 5.0)
    page.keyboard.press("Space")  # a second press never releases it
    time.sleep(0.5)
    assert console.app.panel.settings.estop
    release = page.get_by_role("button", name="Release e-stop")
    release.wait_for(timeout=30000)  # the page follows the server with a lag under load
    release.dispatch_event("click")
    assert wait_for(lambda: not console.app.panel.settings.estop, 10.0)
    # Typing a space into a field is the field's, not an e-stop.
    box = guidance_box(page)
    box.click()
    box.press("Space")
    time.sleep(0.5)
    assert not console.app.panel.settings.estop


def test_live_says_what_to_run_and_the_seek_slider_follows_a_replay(rig):
    """Issue 15, items 8 and 6, in the page: choosing live shows the device program to run; the Seek slider shows
    the replay's position (from the frames' replay_t_s) and its end reads 32, not 31.983333."""
    _, console, _, page, _, driver = rig
    choose(page, "Source", "live")
    page.get_by_text("python -m teleop_app.glove.example_client").first.wait_for(timeout=20000)
    assert "--base-port" in console.app.panel.live_status.content
    choose(page, "Recording", "cube.dgrec (32 s)")
    assert wait_for(lambda: console.app.panel.settings.input_source == "replay", 10.0)
    seek_id = widget_dom_id(console.app.panel.seek)
    thumb = page.locator(f'[id="{seek_id}"] [role=slider]')
    end_label = page.locator(f'[id="{seek_id}"] .mantine-Slider-markLabel').last
    assert wait_for(lambda: end_label.inner_text() == "32", 20.0), end_label.inner_text()
    frames = driver.publisher(keys.GLOVE_FRAME)
    from teleop_app.glove.scripts import DEMO
    from teleop_app.glove.synthetic import SyntheticSource

    frame = SyntheticSource(DEMO).sample(0.0).to_message()
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline and thumb.get_attribute("aria-valuenow") != "12.3":
        frames.put({**frame, "t_s": time.time(), "seq": int(time.monotonic() * 100), "replay_t_s": 12.34})
        time.sleep(0.1)
    assert thumb.get_attribute("aria-valuenow") == "12.3", "the Seek slider did not follow the replay"
    choose(page, "Source", "synthetic")


def test_picking_a_scene_recording_in_the_page_starts_its_task_where_it_was_recorded(rig):
    """Issue 15, item 11, in the page: the scene recording is listed with its task; picking it sets that task and
    the robot starts it from the recorded start (its grasps, its squeezed targets), not from drawn grasps."""
    from teleop_app.recording import read_recording

    _, console, _, page, _, _ = rig
    start = read_recording(DEFAULT_RECORDINGS_ROOT / "cube_reorient_palm_up.dgrec").header.meta["task_start"]
    choose(page, "Recording", f"scene.dgrec (31 s, task {start['task']})")
    s = wait_for(lambda: (st := state_of(console)) is not None and (sc := st.get("scene") or {}).get("task")
                 == start["task"] and sc.get("start_index") == start["start_index"] and not sc.get("pending") and st,
                 30.0)
    assert s, "the robot never started the recorded scene picked in the page"
    assert s["object_name"] == start["object_name"] and s["scene"]["target_index"] == start["target_index"]
    np.testing.assert_allclose(s["scene"]["start_hand_q_target"], start["hand_q_target"], atol=1e-9)
    assert console.app.panel.settings.input_source == "replay" and console.app.panel.task.value == start["task"]


def test_replay_again_in_the_page_starts_the_picked_scene_recording_over(rig):
    """The dropdown fires nothing for the recording already picked: "Replay again" does what a fresh pick does,
    and the robot starts the recorded scene again (a new reset into the same recorded start)."""
    from teleop_app.recording import read_recording

    _, console, _, page, _, _ = rig
    start = read_recording(DEFAULT_RECORDINGS_ROOT / "cube_reorient_palm_up.dgrec").header.meta["task_start"]
    label = f"scene.dgrec (31 s, task {start['task']})"
    if console.app.panel.settings.recording != "scene.dgrec":  # picked already when the test above ran
        choose(page, "Recording", label)

    def recorded_scene():
        st = state_of(console)
        sc = (st or {}).get("scene") or {}
        return (sc.get("task") == start["task"] and sc.get("start_index") == start["start_index"]
                and not sc.get("pending") and sc)

    scene = wait_for(recorded_scene, 30.0)
    assert scene, "the robot never started the recorded scene picked in the page"
    before, seek_seq = scene["reset_count"], console.app.panel.settings.replay_seek_seq
    button = page.get_by_role("button", name="Replay again")
    assert wait_for(button.is_enabled, 30.0), "Replay again stays disabled with a recording picked"
    button.dispatch_event("click")
    assert wait_for(lambda: console.app.panel.settings.replay_seek_seq == seek_seq + 1, 10.0), "the click fired nothing"
    again = wait_for(lambda: (sc := recorded_scene()) and sc["reset_count"] > before and sc, 30.0)
    assert again, "the robot did not start the recorded scene again"
    np.testing.assert_allclose(again["start_hand_q_target"], start["hand_q_target"], atol=1e-9)
    assert console.app.panel.settings.input_source == "replay" and console.app.panel.settings.replay_seek_s == 0.0
