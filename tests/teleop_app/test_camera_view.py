"""The console's camera view: the input node sends camera/view (a JPEG with the landmarks drawn, the tracking
state and rate) for a camera source, and the camera panel shows it, chooses the source and works the clutch."""
import dataclasses
import threading
import time

import numpy as np

from teleop_app.bus import Bus, find_free_base_port, keys
from teleop_app.nodes.input import InputNode, InputNodeConfig
from teleop_app.topology import NODE_TABLE, TopologyConfig
from web.camera_panel import CameraPanel, decode_jpeg
from web.settings import ConsoleSettings


def test_input_node_sends_the_camera_picture_with_its_state(hand_clips):
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    with Bus(topo.bus_for("console"), node="console") as sub_bus, Bus(topo.bus_for("input"), node="input") as bus:
        views = []
        sub_bus.subscribe(keys.CAMERA_VIEW, views.append)
        cfg = InputNodeConfig(source="camera", duration_s=3.0, heartbeat_hz=0, follow_config=False,
                              camera_view_hz=10.0)
        cfg.camera.video = str(hand_clips["right"])
        cfg.camera.loop = True
        node = InputNode(cfg, bus)
        stats = node.run()
        node.close()
        time.sleep(0.1)
    # Counts stay loose: on a loaded 2-core machine tracking may run at a few frames per second.
    assert stats.published >= 3
    assert 3 <= len(views) <= 35, len(views)
    tracked = [v for v in views if v["state"] == "tracked"]
    assert tracked and tracked[-1]["tracking_hz"] > 0 and "tracked" in tracked[-1]["status"]
    img = decode_jpeg(bytes(tracked[-1]["image"]["jpeg"]))
    assert img.shape == (240, 320, 3)  # the 640x480 stream at 320 wide
    # The skeleton is drawn: green right-hand bones in the picture.
    rgb = img.astype(int)
    green = (rgb[..., 1] > 150) & (rgb[..., 1] - np.maximum(rgb[..., 0], rgb[..., 2]) > 60)
    assert green.sum() > 30, green.sum()


def test_camera_panel_shows_the_view_and_edits_the_settings(server):
    settings = [ConsoleSettings()]
    lock = threading.Lock()

    def edit(client_id=None, **changes):  # client_id: the tab (ControlPanel.edit refuses a read-only one)
        with lock:
            settings[0] = dataclasses.replace(settings[0], **changes)

    panel = CameraPanel(server, lambda: settings[0], edit)
    assert panel.clutch.label.startswith("CLUTCH: engaged")
    panel.clutch.value = True  # a click
    assert settings[0].clutch_engaged is False
    panel.update(None, settings[0])
    assert panel.clutch.label.startswith("CLUTCH: out") and "no camera input" in panel.state.content
    panel.fingers.value = True
    assert settings[0].fingers_paused is True

    panel.device.value = 2
    panel.mirror.value = True
    panel.use.value = True
    assert (settings[0].input_source, settings[0].camera_device, settings[0].camera_mirror) == ("camera", 2, True)

    import cv2

    picture = np.zeros((60, 80, 3), dtype=np.uint8)
    picture[:, :40] = (0, 0, 255)  # BGR red on the left
    ok, jpeg = cv2.imencode(".jpg", picture)
    view = {"seq": 4, "state": "wrong_hand", "tracking_hz": 0.0, "source": "camera 2",
            "status": "wrong hand (the robot follows the right one)",
            "image": {"jpeg": np.frombuffer(jpeg.tobytes(), np.uint8), "width": 80, "height": 60}}
    panel.update(view, settings[0])
    assert "wrong hand" in panel.state.content and panel.shown_state == "wrong_hand"
    shown = panel.image.image
    assert shown.shape == (60, 80, 3) and shown[30, 10, 0] > 200 and shown[30, 70, 0] < 50  # RGB, red left
