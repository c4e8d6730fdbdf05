"""The console's camera panel in a real browser (headless Debian Chromium): the clutch and finger-pause keys and
buttons change app_config, and the camera picture sent by the input side is shown in the page."""
import threading
from pathlib import Path

import numpy as np
import pytest

from helpers import CHROMIUM, wait_for  # noqa: E402 (shared browser settings)
from helpers import CHROMIUM_ARGS as ARGS
from teleop_app.bus import Bus, find_free_base_port, keys

if not Path(CHROMIUM).exists():
    pytest.skip(f"{CHROMIUM} is not installed (make browser-deps)", allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install -e '.[dev]')")

from teleop_app.nodes.console import ConsoleNode, ConsoleNodeConfig  # noqa: E402
from teleop_app.topology import NODE_TABLE, TopologyConfig  # noqa: E402


def test_clutch_key_and_camera_picture_in_the_page():
    import cv2

    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    console_bus = Bus(topo.bus_for("console"), node="console")
    node = ConsoleNode(ConsoleNodeConfig(port=0, state_file="", adopt_wait_s=0.1, render_hz=20.0, render_min_hz=20.0), console_bus)
    thread = threading.Thread(target=node.run, daemon=True)
    thread.start()
    input_bus = Bus(topo.bus_for("input"), node="input")
    configs = []
    input_bus.subscribe(keys.APP_CONFIG, lambda m: configs.append(m["extra"]))
    view = input_bus.publisher(keys.CAMERA_VIEW)
    assert view.wait_matched(10.0)
    picture = np.zeros((120, 160, 3), dtype=np.uint8)
    picture[:, :80] = (0, 200, 0)
    jpeg = np.frombuffer(cv2.imencode(".jpg", picture)[1].tobytes(), np.uint8)
    try:
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
            page = browser.new_page(viewport={"width": 760, "height": 540})
            page.goto(node.url)
            page.get_by_text("CLUTCH: engaged").wait_for(timeout=60000)
            stop = threading.Event()

            def send_views():  # the input node's picture, 5 per second
                while not stop.is_set():
                    view.publish(source="camera 0", state="tracked", status="tracking, 30 Hz", tracking_hz=30.0,
                                 image={"jpeg": jpeg, "width": 160, "height": 120})
                    stop.wait(0.2)

            sender = threading.Thread(target=send_views, daemon=True)
            sender.start()
            page.get_by_text("camera 0: tracking, 30 Hz").wait_for(timeout=20000)
            assert page.locator("img").count() >= 1
            stop.set()
            sender.join(2)
            assert page.evaluate("window.__dexgenCameraKeys === true"), "the key listener is not in the page"
            page.evaluate("document.activeElement && document.activeElement.blur()")  # keys to the page
            page.keyboard.press("c")
            assert wait_for(lambda: configs and configs[-1].get("clutch_engaged") is False, 15.0), configs[-1:]
            assert wait_for(lambda: "CLUTCH: out" in page.inner_text("body"), 30.0), (
                   node.camera_panel.clutch.label, page.inner_text("body")[-900:])
            page.keyboard.press("f")
            assert wait_for(lambda: configs[-1].get("fingers_paused") is True, 15.0)
            page.keyboard.press("c")  # and back in
            assert wait_for(lambda: configs[-1].get("clutch_engaged") is True, 15.0)
            browser.close()
    finally:
        node.stop()
        thread.join(5)
        node.close()
        input_bus.close()
        console_bus.close()
