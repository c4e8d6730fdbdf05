"""web.panels and web.app without a browser: settings round-trip through app_config, clamping, recordings, ghost labels."""
import dataclasses
import time

import numpy as np
import pytest

from controller.world import SceneConfig, build_scene
from web import (
    ConsoleApp,
    ConsoleAppConfig,
    ConsoleSettings,
    ControlPanel,
    HoldTimer,
    NodeStatusRow,
    PanelConfig,
    RecordingEntry,
    clamp_settings,
    correction_size_mm,
    ghost_labels,
    status_markdown,
)
from web.scene import GHOST_GUIDED
from web.viser_private import page_clicks, page_sets, page_submits, page_types


def test_settings_round_trip_through_app_config():
    s = ConsoleSettings(assist=True, guidance_strength=2.5, ddim_steps=8, mode="precision_rotation",
                        input_source="replay", recording="a.dgrec", replay_speed=2.0, reset_seq=3, estop=True)
    fields = s.app_config_fields(origin="me")
    assert set(fields) == {"assist", "guidance_strength", "ddim_steps", "mode", "input_source", "object_name",
                           "estop", "extra"}
    assert fields["extra"]["origin"] == "me" and fields["extra"]["replay_speed"] == 2.0
    back = ConsoleSettings.from_app_config(fields)
    assert back == s
    # A message from an older or foreign publisher: missing or mistyped extras keep the base values.
    partial = {**fields, "extra": {"replay_speed": "fast", "gesture": "open"}}
    base = ConsoleSettings(replay_speed=1.5)
    got = ConsoleSettings.from_app_config(partial, base=base)
    assert got.replay_speed == 1.5 and got.gesture == "open" and got.assist is True


def test_app_config_fields_pass_the_bus_schema():
    from teleop_app.bus import make

    make("app_config", t_s=0.0, seq=0, **ConsoleSettings().app_config_fields("x"))


def test_clamp_settings_reports_each_change():
    cfg = PanelConfig(guidance_range=(0.0, 10.0), ddim_steps_range=(1, 50))
    s, notes = clamp_settings(ConsoleSettings(guidance_strength=99.0, ddim_steps=0, mode="bogus"), cfg)
    assert s.guidance_strength == 10.0 and s.ddim_steps == 1 and s.mode == "default"
    assert len(notes) == 3 and "clamped to 10" in notes[0]
    same, none = clamp_settings(ConsoleSettings(), cfg)
    assert none == [] and same == ConsoleSettings()


def test_gui_edit_is_clamped_shown_and_published_once(server):
    got = []
    panel = ControlPanel(server, PanelConfig(), got.append)
    panel.guidance.value = "42"  # as if typed in the page: a draft, nothing is applied per keystroke
    assert not got and panel.settings.guidance_strength == 0.2
    panel.guidance_form.submit()  # Enter (or the box losing focus)
    assert got and got[-1].guidance_strength == 10.0
    assert panel.notice.visible and "clamped" in panel.notice.content
    assert 'data-alpha="10"' in panel.guidance_in_force.content and "in force" in panel.guidance_in_force.content
    # The box keeps what was typed (never written while the operator may type on); "in force" says what applies.
    time.sleep(panel.cfg.settle_s + 0.3)
    assert panel.guidance.value == "42"
    # A change from elsewhere is written into the box when it holds no uncommitted typing ...
    panel.apply(dataclasses.replace(panel.settings, guidance_strength=0.3))
    assert panel.guidance.value == "0.3" and 'data-alpha="0.3"' in panel.guidance_in_force.content
    # ... and not while it does: the draft stays, the in-force line follows the bus.
    panel.guidance.value = "0.5"
    panel.apply(dataclasses.replace(panel.settings, guidance_strength=0.4))
    assert panel.guidance.value == "0.5" and 'data-alpha="0.4"' in panel.guidance_in_force.content
    panel.guidance.value = "abc"
    panel.guidance_form.submit()
    assert panel.settings.guidance_strength == 0.4 and "not a number" in panel.notice.content
    n = len(got)
    panel.assist.value = True
    assert len(got) == n + 1 and got[-1].assist is True
    # A received config is shown without being published again.
    panel.apply(dataclasses.replace(panel.settings, assist=False, ddim_steps=7))
    assert panel.assist.value is False and panel.ddim_steps.value == 7 and len(got) == n + 1
    # The e-stop button engages only (a second click keeps it on); the release button releases it.
    panel.estop_button.value = True  # a click (a button's callbacks run on every assignment)
    assert got[-1].estop is True and "ON" in panel.estop_button.label and panel.release_button.visible
    panel.estop_button.value = True
    assert panel.settings.estop is True
    panel.release_button.value = True
    assert got[-1].estop is False and not panel.release_button.visible


def test_recording_picker_shows_damaged_and_missing_without_selecting_them(server):
    entries = [RecordingEntry("good.dgrec", duration_s=12.0, frames=700),
               RecordingEntry("broken.dgrec", ok=False, status="unreadable: bad magic")]
    got = []
    panel = ControlPanel(server, PanelConfig(), got.append, list_recordings=lambda: entries,
                         initial=ConsoleSettings(recording="gone.dgrec"))
    labels = panel.recording.options
    assert any("broken.dgrec" in x and "unreadable" in x for x in labels)
    assert any("gone.dgrec" in x and "missing" in x for x in labels)
    panel.recording.value = next(x for x in labels if "broken" in x)
    assert not got, "a damaged recording must not be sent to the input node"
    assert "not selected" in panel.notice.content
    panel.recording.value = next(x for x in labels if x.startswith("good.dgrec"))
    assert got[-1].recording == "good.dgrec" and got[-1].input_source == "replay"
    assert panel.seek.max == 12.0


def test_picking_a_scene_recording_starts_its_task_there_and_a_task_by_hand_draws_anew(server):
    """Issue 15, item 11: a recording that carries its task start sets the task, the object and that start."""
    start = {"task": "reorient_large_up", "object_name": "cube_large", "wrist": "palm_up", "start_index": 3}
    entries = [RecordingEntry("scene.dgrec", duration_s=31.0, frames=1800, task_start=start),
               RecordingEntry("gesture.dgrec", duration_s=32.0, frames=1900)]
    got = []
    tasks = ("free", "reorient_large_up", "regrasp_ball")
    panel = ControlPanel(server, PanelConfig(tasks=tasks, task_objects={"reorient_large_up": "cube_large",
                                                                        "regrasp_ball": "ball"}),
                         got.append, list_recordings=lambda: entries, initial=ConsoleSettings(object_name="ball"))
    label = next(x for x in panel.recording.options if x.startswith("scene.dgrec"))
    assert "task reorient_large_up" in label
    panel.recording.value = label
    s = got[-1]
    assert (s.recording, s.input_source, s.task, s.object_name) == ("scene.dgrec", "replay", "reorient_large_up",
                                                                    "cube_large")
    assert s.task_start == start and s.app_config_fields()["extra"]["task_start"] == start
    assert panel.task.value == "reorient_large_up"
    panel.task.value = "regrasp_ball"  # another task by hand: its start is drawn, not the recorded one
    assert got[-1].task == "regrasp_ball" and got[-1].task_start == {}
    panel.recording.value = next(x for x in panel.recording.options if x.startswith("gesture.dgrec"))
    assert got[-1].task_start == {} and got[-1].task == "regrasp_ball"  # a plain recording leaves the task alone
    panel.recording.value = label
    assert got[-1].task_start == start and got[-1].task == "reorient_large_up"


def test_replay_again_plays_the_picked_recording_again_as_a_fresh_pick_does(server):
    """Picking the recording already picked fires nothing (the dropdown did not change): "Replay again" replays it
    from its start and, for a scene recording, resets the robot into the recorded start (after a task by hand too)."""
    start = {"task": "reorient_large_up", "object_name": "cube_large", "wrist": "palm_up", "start_index": 3}
    entries = [RecordingEntry("scene.dgrec", duration_s=31.0, frames=1800, task_start=start),
               RecordingEntry("gesture.dgrec", duration_s=32.0, frames=1900),
               RecordingEntry("broken.dgrec", ok=False, status="unreadable: bad magic")]
    got = []
    panel = ControlPanel(server, PanelConfig(tasks=("free", "reorient_large_up"),
                                             task_objects={"reorient_large_up": "cube_large"}),
                         got.append, list_recordings=lambda: entries)
    assert panel.replay_again.disabled, "nothing picked: nothing to replay again"
    panel.replay_again.value = True  # a click that raced the button's disabling: told, nothing sent
    assert not got and "nothing to replay" in panel.notice.content
    panel.recording.value = next(x for x in panel.recording.options if x.startswith("gesture.dgrec"))
    assert not panel.replay_again.disabled
    n, picked = len(got), got[-1]
    panel.replay_again.value = True
    s = got[-1]
    assert len(got) == n + 1 and s.recording == "gesture.dgrec" and s.input_source == "replay"
    assert (s.replay_seek_s, s.replay_seek_seq, s.reset_seq) == (0.0, picked.replay_seek_seq + 1, picked.reset_seq)
    panel.recording.value = next(x for x in panel.recording.options if x.startswith("scene.dgrec"))
    picked = got[-1]
    panel.replay_again.value = True
    s = got[-1]
    assert s.task_start == start and s.task == "reorient_large_up"
    assert (s.replay_seek_seq, s.reset_seq) == (picked.replay_seek_seq + 1, picked.reset_seq + 1)
    panel.task.value = "free"  # the task changed by hand; replaying the scene recording starts its scene again
    panel.replay_again.value = True
    assert got[-1].task == "reorient_large_up" and got[-1].task_start == start
    panel.recording.value = next(x for x in panel.recording.options if x.startswith("broken.dgrec"))
    assert panel.settings.recording == "scene.dgrec" and not panel.replay_again.disabled  # refused, still picked


def test_seek_slider_follows_the_replay_and_ends_at_a_round_duration(server):
    """Issue 15, item 6: the Seek slider shows the playback position; its end label is not "31.983333"."""
    entries = [RecordingEntry("cube.dgrec", duration_s=31.983333, frames=1900)]
    got = []
    panel = ControlPanel(server, PanelConfig(), got.append, list_recordings=lambda: entries,
                         initial=ConsoleSettings(recording="cube.dgrec", input_source="replay"))
    assert panel.seek.max == 32.0
    panel.set_replay_position(12.34)
    assert panel.seek.value == 12.3 and "12.3 s / 32 s" in panel.replay_status.content and not got  # not a seek
    panel.seek.value = 20.0  # the operator drags: a seek, and the position no longer moves the thumb meanwhile
    assert got[-1].replay_seek_s == 20.0 and got[-1].replay_seek_seq == 1
    panel.set_replay_position(12.5)
    assert panel.seek.value == 20.0
    time.sleep(panel.cfg.settle_s + 0.3)
    panel.set_replay_position(20.1)
    assert panel.seek.value == 20.1 and len(got) == 1


def test_recording_listing_failure_is_shown(server):
    def boom():
        raise OSError("disk on fire")
    panel = ControlPanel(server, PanelConfig(), lambda s: None, list_recordings=boom)
    assert "disk on fire" in panel.notice.content


def test_ghost_labels_say_where_each_ghost_comes_from():
    on, off = ConsoleSettings(assist=True), ConsoleSettings(assist=False)
    assert ghost_labels(on, None, None) == ("raw teleop: no command", "DexGen: no controller (assist ON: robot holds)")
    assert ghost_labels(off, {}, None)[1] == "DexGen: no controller"
    action = {"assist": True, "guidance_strength": 2.0, "ddim_steps": 10, "latency_ms": 21.0}
    assert ghost_labels(on, {}, action)[1] == "DexGen-guided (α=2, 10 steps, 21 ms)"
    assert "passthrough" in ghost_labels(off, {}, {**action, "assist": False})[1]


def test_helpers():
    a = np.zeros((2, 8, 3))
    b = np.zeros((2, 8, 3))
    b[0, 0] = [0.003, 0.004, 0.0]
    assert correction_size_mm(a, b) == pytest.approx(5.0)
    h = HoldTimer()
    assert h.update(1.0, True) == 0.0 and h.update(3.5, True) == 2.5 and h.update(4.0, False) == 0.0
    md = status_markdown([NodeStatusRow("robot", "ok", 2.0, 95.0, 0.2, 1.0, False, 3), NodeStatusRow("guidance")])
    assert "| robot | ok | 95 |" in md and "| guidance | **STALE** |" in md and "- **guidance**: not seen" in md
    # Readable at the panel's default width: no table line longer than the panel holds (~60 characters).
    long = NodeStatusRow("recorder", "recording " * 10, 2.0, 1234.0, 12.3, 1234.0, False, 12345)
    table = [ln for ln in status_markdown([long]).splitlines() if ln.startswith("|")]
    assert max(len(ln) for ln in table) <= 60, table


def test_console_app_frame_and_object_change(server):
    settings_seen = []
    app = ConsoleApp(ConsoleAppConfig(port=0), lambda name: build_scene(SceneConfig(object_name=name)),
                     settings_seen.append, object_name="cube_large")
    try:
        from controller.world import ARM_HOME_Q, DEFAULT_HAND_Q
        state = dict(seq=1, sim_time_s=1.0, hand_q=DEFAULT_HAND_Q, arm_q=ARM_HOME_Q, object_name="cube_large",
                     object_pos=np.array([0.55, 0, 0.3]), object_quat=np.array([1.0, 0, 0, 0]),
                     keypoints=np.zeros((8, 3)), command_source="teleop",
                     contacts={"hand_object_contact": True, "object_on_table": False})
        assert app.frame(None, None, None) is False
        assert app.frame(state, None, None) is True
        assert app.scene.label(GHOST_GUIDED) == "DexGen: no controller"
        action = dict(seq=0, hand_q_target=DEFAULT_HAND_Q, keypoint_offsets=np.zeros((2, 8, 3)),
                      input_offsets=np.full((2, 8, 3), 0.001), assist=True, guidance_strength=1.0, ddim_steps=10,
                      latency_ms=12.0)
        app.frame({**state, "seq": 2, "sim_time_s": 2.0}, None, action)
        assert app.scene.ghost_visible(GHOST_GUIDED) and app.scene.label(GHOST_GUIDED).startswith("DexGen-guided")
        assert app.plots.latest("latency_ms") == 12.0 and app.plots.latest("hold_s") == 1.0
        created = app.scene.stats.meshes_created
        app.frame({**state, "seq": 3, "object_name": "ball"}, None, None)
        assert app.object_name == "ball" and app.scene.stats.meshes_created > created
        app.frame({**state, "seq": 4, "object_name": "no_such_object"}, None, None)  # logged, old model kept
        assert app.object_name == "ball"
    finally:
        app.close()


def test_repeated_stale_holds_are_counted_and_warned_about(server):
    """Issue 15, item 7: the robot's "no fresh controller command: holding" shows on the page, not only in the log."""
    app = ConsoleApp(ConsoleAppConfig(port=0), lambda name: build_scene(SceneConfig(object_name=name)),
                     lambda s: None, object_name="cube_large")
    try:
        from controller.world import ARM_HOME_Q, DEFAULT_HAND_Q
        state = dict(seq=1, sim_time_s=1.0, hand_q=DEFAULT_HAND_Q, arm_q=ARM_HOME_Q, object_name="cube_large",
                     object_pos=np.array([0.55, 0, 0.3]), object_quat=np.array([1.0, 0, 0, 0]),
                     keypoints=np.zeros((8, 3)), command_source="hold", contacts={}, stale_holds=0)
        app.frame(state, None, None, now_s=100.0)
        assert app.panel.hold_warning.content == ""
        app.frame({**state, "seq": 2, "stale_holds": 1}, None, None, now_s=110.0)
        assert "1 in all" in app.panel.hold_warning.content and "⚠️" not in app.panel.hold_warning.content
        app.frame({**state, "seq": 3, "stale_holds": 5}, None, None, now_s=130.0)
        assert "⚠️" in app.panel.hold_warning.content and "5×" in app.panel.hold_warning.content
        app.frame({**state, "seq": 4, "stale_holds": 5}, None, None, now_s=400.0)  # quiet for minutes: no warning
        assert "⚠️" not in app.panel.hold_warning.content and "5 in all" in app.panel.hold_warning.content
    finally:
        app.close()


def test_the_hold_warning_counts_each_reason_and_names_the_late_node(server):
    """Issue 25.4: the page said "no fresh controller command" while the robot's log said the operator input was
    old; now it shows the robot's reasons (robot/state safety.stale_causes), counted per reason over the minute."""
    from teleop_app.nodes.stale_causes import causes_report

    app = ConsoleApp(ConsoleAppConfig(port=0), lambda name: build_scene(SceneConfig(object_name=name)),
                     lambda s: None, object_name="cube_large", initial_settings=ConsoleSettings(assist=True))
    try:
        from controller.world import ARM_HOME_Q, DEFAULT_HAND_Q
        state = dict(seq=1, sim_time_s=1.0, hand_q=DEFAULT_HAND_Q, arm_q=ARM_HOME_Q, object_name="cube_large",
                     object_pos=np.array([0.55, 0, 0.3]), object_quat=np.array([1.0, 0, 0, 0]),
                     keypoints=np.zeros((8, 3)), command_source="hold", contacts={}, stale_holds=1,
                     safety={"stale_causes": causes_report({"teleop_input_old": 1}, 0.2)})
        app.frame(state, None, None, now_s=100.0)
        text = app.panel.hold_warning.content
        assert "teleop_input_old 1 (late: input)" in text and "controller" not in text
        causes = causes_report({"teleop_input_old": 5, "action_missing": 2}, 0.2)
        app.frame({**state, "seq": 2, "stale_holds": 7, "safety": {"stale_causes": causes}}, None, None, now_s=130.0)
        text = app.panel.hold_warning.content
        assert "⚠️" in text and "6×" in text  # 6 in the last minute: 4 input, 2 guidance
        assert "**4×** `teleop_input_old`" in text and "late: input" in text
        assert "**2×** `action_missing`" in text and "late: guidance" in text
        assert "no fresh controller command" not in text and "limit 200 ms" in text
    finally:
        app.close()


def test_one_tab_controls_the_settings_and_a_second_is_read_only_until_it_takes_control(server):
    """Issue 24.6: two tabs never fight over α or the e-stop silently."""
    from types import SimpleNamespace

    from web.control import ControlArbiter

    changes = []
    arbiter = ControlArbiter()
    panel = ControlPanel(server, PanelConfig(), changes.append, may_edit=arbiter.may_edit,
                         on_refused=arbiter.refused, on_estop=arbiter.estop_from)
    first, second = (SimpleNamespace(client_id=i, gui=server.gui) for i in (1, 2))
    arbiter.connect(first)
    arbiter.connect(second)
    assert arbiter.holder == 1 and arbiter.may_edit(1) and not arbiter.may_edit(2) and arbiter.may_edit(None)
    banners = {t: arbiter.tab(t).banner for t in (1, 2)}
    assert 'data-role="control"' in banners[1].content and "tab #2" in banners[1].content
    assert 'data-role="read-only"' in banners[2].content and arbiter.tab(2).take.visible

    page_sets(panel.assist, True, client_id=2)  # the read-only tab ticks assist: refused, put back, that tab told
    assert panel.settings.assist is False and panel.assist.value is False and not changes
    assert "not applied" in banners[2].content and arbiter.refusals == 1
    page_clicks(panel.estop_button, client_id=2)  # the E-STOP engages from any tab, and the others are told
    assert panel.settings.estop is True and "E-STOP engaged from tab #2" in banners[1].content
    page_clicks(panel.release_button, client_id=2)  # ... but releasing it needs control
    assert panel.settings.estop is True
    panel.edit(client_id=2, clutch_engaged=False)  # other panels' edits go through the same gate
    assert panel.settings.clutch_engaged is True
    arbiter.take(2)  # the second tab takes control: the first is told who took it
    assert arbiter.holder == 2 and "control taken by tab #2" in banners[1].content
    page_sets(panel.assist, True, client_id=2)
    assert panel.settings.assist is True
    page_sets(panel.assist, False, client_id=1)
    assert panel.settings.assist is True
    arbiter.disconnect(2)  # the holder closes: the tab left takes over
    assert arbiter.holder == 1 and arbiter.may_edit(1) and "closed" in banners[1].content


def test_live_status_says_frames_are_relayed_while_they_come(server):
    """Issue 25.7: the live status said "run the device program…" while its frames were being relayed."""
    from teleop_app.nodes.console import FrameRate

    panel = ControlPanel(server, PanelConfig(live_hint="run the device program"), lambda s: None,
                         initial=ConsoleSettings(input_source="live"))
    assert panel.live_status.visible and "run the device program" in panel.live_status.content
    rate = FrameRate()
    assert rate.update({"seq": 10}, 100.0) is None  # one look: no rate yet
    panel.set_live_relay(rate.update({"seq": 40}, 101.0))
    assert "relaying" in panel.live_status.content and "30 frames/s" in panel.live_status.content
    assert "run the device program" not in panel.live_status.content
    panel.set_live_relay(rate.update({"seq": 40}, 102.0))  # the stream stopped: what to run again
    assert "run the device program" in panel.live_status.content
    panel.set_live_relay(rate.update(None, 103.0))
    assert "run the device program" in panel.live_status.content


def test_two_tabs_setting_alpha_at_5_hz_never_flip_the_value_in_force(server):
    """Issue 24.6's fight: α 0.1 and 5.0 from two tabs at 5 Hz flipped the action 16 times in 35 s. Now only the
    tab in control sets α; the other's submissions are refused (and it is told), so α changes once."""
    from types import SimpleNamespace

    from web.control import ControlArbiter

    changes = []
    arbiter = ControlArbiter()
    panel = ControlPanel(server, PanelConfig(), changes.append, may_edit=arbiter.may_edit,
                         on_refused=arbiter.refused)
    for i in (1, 2):
        arbiter.connect(SimpleNamespace(client_id=i, gui=server.gui))

    def submit(client_id, text):
        page_types(panel.guidance, text)  # the tab's typed text, as it arrives
        page_submits(panel.guidance_form, client_id=client_id)

    for _ in range(35):  # 7 s of both tabs at 5 Hz
        submit(1, "0.1")
        submit(2, "5.0")
    assert [c.guidance_strength for c in changes] == [0.1], "a read-only tab changed α"
    assert panel.settings.guidance_strength == 0.1 and arbiter.refusals == 35


def test_the_command_target_and_filter_switch_live_and_the_settings_in_force_are_shown(server):
    """The DexGen folder switches the guidance target (app_config's extra, which the guidance node puts in force)
    and shows the full settings the controller's newest action was made with."""
    from controller.model import GuidanceSettings
    from web.panels import guidance_in_force_markdown

    got = []
    panel = ControlPanel(server, PanelConfig(), got.append)
    assert (panel.settings.command_motion, panel.settings.command_filter) == ("inverse_dynamics", 0.8)
    panel.command_motion.value = "fk"
    assert got[-1].command_motion == "fk" and got[-1].app_config_fields()["extra"]["command_motion"] == "fk"
    panel.command_filter.value = 0.5
    assert got[-1].command_filter == 0.5 and got[-1].app_config_fields()["extra"]["command_filter"] == 0.5
    s, notes = clamp_settings(ConsoleSettings(command_filter=1.0, command_motion="joints"), PanelConfig())
    assert (s.command_filter, s.command_motion) == (0.95, "fk") and len(notes) == 2
    assert "no controller action" in panel.guidance_settings.content
    panel.set_guidance_in_force(GuidanceSettings().to_dict())
    text = panel.guidance_settings.content
    assert text == guidance_in_force_markdown(GuidanceSettings().to_dict())
    assert all(w in text for w in ("inverse-dynamics motion + 0.75 squeeze", "filter 0.8", "α 0.2", "10 DDIM steps",
                                   "fp32", "shipped"))
    fk = GuidanceSettings().with_command_target("fk")
    assert "FK offset from the keypoints" in guidance_in_force_markdown(fk.to_dict())


def test_a_sender_that_is_not_a_console_names_the_extras_it_means():
    """Issue 27: one app_config builder. A fault rig or an evaluation sends only the extras it names, so the robot
    keeps its own task (a console's full extra would set task "free")."""
    s = ConsoleSettings(assist=True, command_filter=0.5, task="regrasp_ball")
    assert s.app_config_fields(extra_fields=())["extra"] == {}
    assert s.app_config_fields("rig", extra_fields=("command_filter",))["extra"] == {"command_filter": 0.5,
                                                                                  "origin": "rig"}
    assert s.app_config_fields()["extra"]["task"] == "regrasp_ball"  # the console: every setting
    with pytest.raises(ValueError, match="no_such"):
        s.app_config_fields(extra_fields=("no_such",))


def test_loading_banner_and_first_view_on_the_hand(server):
    """Issue 25.1: the page says what it waits for, and the first robot state aims the view at the hand."""
    from controller.world import ARM_HOME_Q, DEFAULT_HAND_Q
    from web.loading import NO_STATE

    app = ConsoleApp(ConsoleAppConfig(port=0), lambda name: build_scene(SceneConfig(object_name=name)),
                     lambda s: None, object_name="cube_large")
    try:
        assert app.loading.showing == NO_STATE and app.loading.text.visible
        state = dict(seq=1, sim_time_s=1.0, hand_q=DEFAULT_HAND_Q, arm_q=ARM_HOME_Q, object_name="cube_large",
                     object_pos=np.array([0.55, 0, 0.3]), object_quat=np.array([1.0, 0, 0, 0]),
                     keypoints=np.zeros((8, 3)), command_source="hold", contacts={},
                     scene={"task": "regrasp_ball", "pending": True})
        app.frame(state, None, None)
        assert "regrasp_ball" in app.loading.showing and app.loading.bar.visible
        pos, look = app.camera_aim
        hand = app.scene.hand_centre()
        assert np.linalg.norm(look - hand) < 0.15 and np.linalg.norm(pos - hand) < 0.55
        np.testing.assert_allclose(app.server.initial_camera.look_at, look)
        app.frame({**state, "seq": 2, "scene": {"task": "regrasp_ball", "pending": False}}, None, None)
        assert app.loading.showing == "" and not app.loading.text.visible and not app.loading.bar.visible
        app.frame({**state, "seq": 3, "arm_q": ARM_HOME_Q + 0.3}, None, None)
        assert app.camera_aim[1] is look  # aimed once: later the operator's camera is left alone
    finally:
        app.close()
