"""The trial panel without a bus: status box, refusals shown (never raised), next-slot suggestion; the mocap hand drawn at the robot's reported base pose."""
import numpy as np

from controller.world import DEFAULT_HAND_Q, SceneConfig, build_scene
from web import ConsoleApp, ConsoleAppConfig, TrialCallbacks, TrialChoices, TrialPanel, status_html
from web.viser_private import page_clicks


def test_status_html_shows_running_fall_and_last_result():
    running = status_html({"state": "running", "trial_id": "t1", "participant": "P01", "task": "regrasp_ball",
                           "label": "B", "elapsed_s": 12.34, "remaining_s": 47.66, "episode_length_s": 60.0,
                           "time_to_fall_s": 3.2})
    assert 'data-state="running"' in running and "condition B" in running and "fell at 3.2 s" in running
    assert "12.3 s of 1:00" in running
    idle = status_html({"state": "idle", "last_result": {"trial_id": "t1", "outcome": "failure",
                                                         "end_reason": "fall", "time_to_fall_s": 3.2}})
    assert 'data-state="idle"' in idle and "failure (fall)" in idle
    fam = status_html({"state": "familiarizing", "participant": "P01", "label": "A",
                       "familiarization_remaining_s": 90.0})
    assert "1:30 left" in fam and "<script>" not in status_html({"state": "running", "task": "<script>"})


def test_panel_calls_back_and_shows_refusals(server):
    calls = []

    def start(participant, task, label):
        if calls:
            raise RuntimeError("trial t1 is running: stop it before starting another")
        calls.append((participant, task, label))
        return "t1"

    cb = TrialCallbacks(start=start, stop=lambda: None, mark=lambda outcome: calls.append(outcome),
                        note=lambda text: "t1", familiarize=lambda p, label: 60.0, stop_familiarization=lambda: None,
                        add_participant=lambda pid: ["P01", pid], next_slot=lambda p: ("screwdriver_use", "B"))
    panel = TrialPanel(server, TrialChoices("pilot", ("P01",), ("A", "B"), ("regrasp_ball", "screwdriver_use"),
                                            blinded=True), cb)
    page_clicks(panel.next_button)
    assert panel.task.value == "screwdriver_use" and panel.condition.value == "B"
    page_clicks(panel.start_button)
    assert calls == [("P01", "screwdriver_use", "B")] and panel.message == "started t1"
    page_clicks(panel.start_button)  # refused: shown in the panel, not raised
    assert panel.message.startswith("start refused: trial t1 is running") and 'data-error="true"' in \
        panel.message_box.content
    page_clicks(panel.note_button)  # an empty note is refused too
    assert "empty" in panel.message
    panel.new_participant.value = "P02"
    page_clicks(panel.add_button)
    assert tuple(panel.participant.options) == ("P01", "P02") and panel.participant.value == "P02"


def test_mocap_hand_is_drawn_at_the_reported_base_pose(server):
    app = ConsoleApp(ConsoleAppConfig(port=0), lambda name: build_scene(SceneConfig(with_arm=False,
                                                                                    object_name=name)),
                     lambda s: None, object_name="cube_large")
    try:
        base = np.array([0.40, 0.05, 0.55])
        state = dict(seq=1, sim_time_s=1.0, hand_q=DEFAULT_HAND_Q, arm_q=np.zeros(7), object_name="cube_large",
                     object_pos=np.array([0.5, 0, 0.5]), object_quat=np.array([1.0, 0, 0, 0]),
                     keypoints=np.zeros((8, 3)), command_source="teleop", contacts={},
                     hand_base_pos=base, hand_base_quat=np.array([1.0, 0, 0, 0]))
        teleop = dict(hand_q_target=DEFAULT_HAND_Q, wrist_pos=np.array([0.3, 0.0, 0.6]),
                      wrist_quat=np.array([1.0, 0, 0, 0]))
        assert app.frame(state, teleop, None)
        pos, _ = app.scene.hand_base_pose()
        np.testing.assert_allclose(pos, base, atol=1e-9)  # the robot's pose wins over the command
    finally:
        app.close()
