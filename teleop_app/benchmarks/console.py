"""Console benchmark (`dexgen bench console`): how many full console frames per second (scene, labels, plots) the page
can be sent, optionally with a headless Chromium tab connected."""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from controller.world import ARM_HOME_Q, DEFAULT_HAND_Q, SceneConfig, build_scene
from teleop_app.benchmarks import UsageError, at_least, with_targets
from web.app import ConsoleApp, ConsoleAppConfig

log = logging.getLogger(__name__)

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--enable-unsafe-swiftshader", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]


def _messages(i: int, rng: np.random.Generator) -> tuple[dict, dict, dict]:
    flex = np.tile([0.0, 1.0, 1.0, 1.0], 4) * 0.25 * (1 + np.sin(0.05 * i))
    state = dict(seq=i, sim_time_s=0.01 * i, hand_q=DEFAULT_HAND_Q + flex, arm_q=ARM_HOME_Q + 0.05 * np.sin(0.02 * i),
                 object_name="cube_large", object_pos=np.array([0.55, 0.0, 0.285]),
                 object_quat=np.array([1.0, 0.0, 0.0, 0.0]), keypoints=np.zeros((8, 3)), command_source="teleop",
                 contacts={"hand_object_contact": True})
    teleop = dict(hand_q_target=DEFAULT_HAND_Q + flex + 0.3, wrist_pos=np.zeros(3), wrist_quat=np.array([1.0, 0, 0, 0]))
    action = dict(seq=i, hand_q_target=DEFAULT_HAND_Q + flex + 0.1, keypoint_offsets=rng.normal(size=(2, 8, 3)) * 0.01,
                  input_offsets=np.full((2, 8, 3), 0.01), assist=True, guidance_strength=1.0, ddim_steps=10,
                  latency_ms=20.0)
    return state, teleop, action


def _first_frame_s(page, timeout_s: float = 240.0) -> float:
    """Seconds until the canvas shows a drawn scene (over 200 colours), polling screenshots from now."""
    import io

    from PIL import Image

    t0 = time.perf_counter()
    while time.perf_counter() - t0 < timeout_s:
        png = page.locator("canvas").first.screenshot(timeout=timeout_s * 1e3)
        img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).reshape(-1, 3)
        if len(np.unique(img[::7], axis=0)) > 200:
            return time.perf_counter() - t0
    return float("nan")


FRAMES_PER_S_TARGET = 30.0  # what the page must be sent (README); the running app renders at render_hz, 40 Hz


@dataclass
class Config:
    seconds: float = 5.0
    browser: bool = False  # connect a headless Chromium tab while measuring (and time its first frame)
    robot_meshes: bool = True  # the robot's own meshes; false: the MJCF's primitives (SceneViewConfig.robot_meshes)
    SHORT: ClassVar[dict] = {"seconds": 2.0}  # under `dexgen bench all`


def run(cfg: Config) -> dict:
    """Frames/s of ConsoleApp.frame with fresh messages every frame; with `browser`, one Chromium tab is connected."""
    seconds, browser = cfg.seconds, cfg.browser
    from web.scene import SceneViewConfig

    app = ConsoleApp(ConsoleAppConfig(port=0, scene=SceneViewConfig(robot_meshes=cfg.robot_meshes)),
                     lambda name: build_scene(SceneConfig(object_name=name)), lambda s: None)
    rng = np.random.default_rng(0)
    result: dict = {"browser": browser, "seconds": seconds}
    try:
        def measure() -> None:
            n, t0 = 0, time.perf_counter()
            while time.perf_counter() - t0 < seconds:
                app.frame(*_messages(n, rng))
                n += 1
            result["frames_per_s"] = n / (time.perf_counter() - t0)
            result["scene_update_ms"] = app.scene.stats.last_update_ms

        if not browser:
            measure()
            return with_targets(result, {"frames_per_s": at_least(result["frames_per_s"], FRAMES_PER_S_TARGET)})
        if not Path(CHROMIUM).exists():
            raise UsageError(f"{CHROMIUM} is missing (make browser-deps)")
        from playwright.sync_api import sync_playwright

        with sync_playwright() as pw:
            b = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
            page = b.new_page(viewport={"width": 760, "height": 540})
            t0 = time.perf_counter()
            page.goto(app.url)
            page.wait_for_selector("#dexgen-assist-banner", timeout=240000)
            result["panel_s"] = round(time.perf_counter() - t0, 2)
            result["first_frame_s"] = round(_first_frame_s(page) + result["panel_s"], 2)
            measure()
            result["clients"] = app.clients
            b.close()
        return with_targets(result, {"frames_per_s": at_least(result["frames_per_s"], FRAMES_PER_S_TARGET)})
    finally:
        app.close()

