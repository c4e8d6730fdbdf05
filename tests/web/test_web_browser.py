"""The console in a real browser (headless Debian Chromium via Playwright): connects, draws the hand and both ghosts, assist toggles over the bus, tabs stay in sync, trials run from the page."""
import io
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import ARTIFACTS, CHROMIUM, wait_for  # noqa: E402 (shared browser settings)
from helpers import BROWSER_VIEWPORT as VIEWPORT
from helpers import CHROMIUM_ARGS as ARGS
from teleop_app.bus import Bus, find_free_base_port, keys

if not Path(CHROMIUM).exists():
    pytest.skip(f"{CHROMIUM} is not installed (make browser-deps)", allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install -e '.[dev]')")

from controller.world import ARM_HOME_Q, DEFAULT_HAND_Q, HandKinematics  # noqa: E402
from teleop_app.nodes.console import ConsoleNode, ConsoleNodeConfig  # noqa: E402
from teleop_app.recording import read_recording  # noqa: E402
from teleop_app.topology import NODE_TABLE, TopologyConfig  # noqa: E402
from teleop_app.trials import Study, StudyConfig, read_log  # noqa: E402
from web.scene import GHOST_GUIDED, GHOST_TARGET, GHOST_TELEOP, GHOSTS  # noqa: E402

FLEXION = np.tile([0.0, 1.0, 1.0, 1.0], 4)  # curl the fingers, leave abduction alone


class FakeRig:
    """Robot state and teleop commands at 50 Hz, and a stand-in controller that answers with assist as configured."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self.state = bus.publisher(keys.ROBOT_STATE)
        self.teleop = bus.publisher(keys.TELEOP_COMMAND)
        self.action = bus.publisher(keys.CONTROLLER_ACTION)
        self.config = bus.latest(keys.APP_CONFIG, restart_after_s=float("inf"))
        self.configs: list[dict] = []
        self._lock = threading.Lock()
        bus.subscribe(keys.APP_CONFIG, self._on_config)
        self.kin = HandKinematics()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _on_config(self, msg: dict) -> None:
        with self._lock:
            self.configs.append(msg)

    def configs_since(self, n: int) -> list[dict]:
        with self._lock:
            return self.configs[n:]

    def _run(self) -> None:
        i = 0
        while not self._stop.is_set():
            t = 0.02 * i
            q = DEFAULT_HAND_Q + 0.25 * (1 + np.sin(t)) * FLEXION
            q_cmd = q + 0.35
            kp = self.kin.keypoints(q)
            self.state.publish(
                sim_time_s=t, hand_q=q, hand_qd=np.zeros(16), hand_q_target=q_cmd, keypoints=kp, arm_q=ARM_HOME_Q,
                arm_q_target=ARM_HOME_Q, object_name="cube_large", object_pos=np.array([0.55, 0.0, 0.305]),
                object_quat=np.array([1.0, 0, 0, 0]), contacts={"hand_object_contact": False},
                command_source="teleop", stale=False)
            self.teleop.publish(glove_seq=i, hand_q_target=q_cmd, keypoints=kp, wrist_pos=np.array([0.55, 0, 0.5]),
                                wrist_quat=np.array([1.0, 0, 0, 0]), arm_q_target=ARM_HOME_Q)
            if i % 5 == 0:
                cfg = self.config.get()
                assist = bool(cfg["assist"]) if cfg is not None else False
                dx_in = np.zeros((2, 8, 3))
                dx_in[:, 4:, 0] = 0.01
                self.action.publish(
                    command_seq=i, hand_q_target=q + (0.15 if assist else 0.35), keypoint_offsets=dx_in * 0.4,
                    input_offsets=dx_in, assist=assist, guidance_strength=1.0, ddim_steps=10, latency_ms=20.0)
            i += 1
            self._stop.wait(0.02)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    console_bus = Bus(topo.bus_for("console"), node="console")
    study = Study.create(tmp_path_factory.mktemp("studies") / "pilot", StudyConfig(
        name="pilot", tasks=["regrasp_ball", "screwdriver_use"], participants=["P01", "P02"], blinded=True))
    node = ConsoleNode(ConsoleNodeConfig(port=0, state_file="", adopt_wait_s=0.1, render_hz=40.0,
                                         render_min_hz=40.0,  # the full rate: pacing is test_render_pacing's
                                         study=str(study.dir)), console_bus)
    thread = threading.Thread(target=node.run, daemon=True)
    thread.start()
    test_bus = Bus(topo.bus_for("driver"), node="driver")
    fake = FakeRig(test_bus)
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
        try:
            yield node, fake, browser
        finally:
            browser.close()
            fake.close()
            node.stop()
            thread.join(5)
            node.close()
            test_bus.close()
            console_bus.close()


@pytest.fixture(scope="module")
def page(rig):
    node, _, browser = rig
    p = browser.new_page(viewport=VIEWPORT)
    p.goto(node.url)
    yield p
    if not p.is_closed():
        p.close()


@pytest.fixture(scope="module")
def second_tab(rig, page):
    """One second tab for the tests that need two: a tab costs ~20 s of SwiftShader start-up on this machine."""
    _, _, browser = rig
    other = browser.new_page(viewport=VIEWPORT)
    yield other
    if not other.is_closed():
        other.close()


_CDP: dict[int, object] = {}


def set_frozen(tab, frozen: bool) -> None:
    """Freeze a tab's rendering (CDP) while another works: SwiftShader draws on the shared CPU cores. A frozen
    tab's websocket messages queue up and are handled when it thaws."""
    if tab.is_closed():
        return
    cdp = _CDP.setdefault(id(tab), tab.context.new_cdp_session(tab))
    cdp.send("Page.setWebLifecycleState", {"state": "frozen" if frozen else "active"})


def guidance_box(tab):
    """The α box (committed on Enter or blur)."""
    return tab.locator("form:has(#dexgen-alpha-in-force) input").first


def take_control(tab) -> None:
    """Press "Take control" in a read-only tab (console arbitration, issue 24.6); nothing if it has control."""
    tab.locator("#dexgen-control").wait_for(timeout=30000)
    if tab.locator("#dexgen-control").get_attribute("data-role") != "control":
        tab.get_by_role("button", name="Take control").dispatch_event("click")
        tab.locator("#dexgen-control[data-role=control]").wait_for(timeout=30000)


def canvas_png(page) -> bytes:
    return page.locator("canvas").first.screenshot(timeout=90000)  # SwiftShader on a loaded machine: seconds a frame


def test_page_connects_and_draws_hand_and_both_ghosts(rig, page):
    node, _, _ = rig
    page.wait_for_selector("#dexgen-assist-banner", timeout=30000)
    assert wait_for(lambda: node.app.clients >= 1, 10.0), "the server never saw the browser connect"
    # Server side: the hand and both ghosts exist and are shown.
    scene = node.app.scene
    assert "robot/box" in scene.nodes  # the object (the robot's links are meshes: the next test)
    assert any(k.startswith("mesh/ghosts:") for k in scene.nodes), "no ghost hand meshes"
    assert wait_for(lambda: scene.ghost_visible(GHOST_TELEOP) and scene.ghost_visible(GHOST_GUIDED), 10.0)
    assert wait_for(lambda: node.app.fps >= 30, 10.0), f"scene fps {node.app.fps:.0f} < 30"
    # Page side: the canvas is not blank (many colours, real contrast) once the scene has faded in.
    from PIL import Image

    def rendered():
        img = np.asarray(Image.open(io.BytesIO(canvas_png(page))).convert("RGB")).reshape(-1, 3)
        colours = len(np.unique(img[::7], axis=0))
        return (colours, float(img.std())) if colours > 200 and img.std() > 10 else None

    time.sleep(1.0)  # the client fades the scene in
    got = wait_for(rendered, 20.0, 1.0)
    assert got is not None, "the canvas stayed blank"
    page.get_by_text("Guided ghost:").wait_for(timeout=10000)
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "console.png"))


def _project(cam_pos, look_at, fov_rad, point, size):
    """Pixel (x, y) of a world point through a pinhole camera with up +z (Viser's fov is vertical)."""
    cam_pos, look_at = np.asarray(cam_pos, float), np.asarray(look_at, float)
    fwd = (look_at - cam_pos) / np.linalg.norm(look_at - cam_pos)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    rel = np.asarray(point, float) - cam_pos
    f = 0.5 * size[1] / np.tan(fov_rad / 2)
    return size[0] / 2 + f * (rel @ right) / (rel @ fwd), size[1] / 2 - f * (rel @ up) / (rel @ fwd)


def test_robot_is_drawn_with_its_meshes_and_the_first_view_is_on_the_hand(rig, page):
    """Issue 25.1: the arm was white capsules and the hand dark primitives, small in a default view the table
    filled. Now every Panda and Allegro link is a mesh of the robot's own (example-robot-data), and the first view
    is aimed at the hand and its object, from close enough that the hand fills part of it."""
    from PIL import Image

    from web.robot_meshes import ALLEGRO_BODIES, PANDA_BODIES

    node, _, _ = rig
    page.wait_for_selector("#dexgen-assist-banner", timeout=30000)
    scene = node.app.scene
    # Server side: the scene tree holds mesh nodes for every link of the robot, and no primitive draws them.
    assert scene.meshes is not None, "the robot is drawn with the MJCF's primitives"
    assert scene.meshes.bodies == set(ALLEGRO_BODIES.values()) | set(PANDA_BODIES.values())
    mesh_nodes = {k: h for k, h in scene.nodes.items() if k.startswith("mesh/")}
    assert len(mesh_nodes) >= 20 and all(h.name.startswith("/dexgen/") for h in mesh_nodes.values())
    m = scene.model
    drawn = {m.body(int(m.geom_bodyid[g])).name for layer in ("robot", *GHOSTS, GHOST_TARGET)
             if layer == "robot" or scene.has_ghost(layer) for geoms in scene.primitive_instances(layer).values() for g in geoms}
    assert drawn.isdisjoint(scene.meshes.bodies), f"links still drawn as primitives: {drawn & scene.meshes.bodies}"
    # The first view: aimed at the hand, within half a metre (the old default sat 0.8 m off, the table filling it).
    assert wait_for(lambda: node.app.camera_framed, 10.0)
    pos, look = node.app.camera_aim
    hand = scene.hand_centre()
    assert np.linalg.norm(pos - hand) < 0.55, f"the camera is {np.linalg.norm(pos - hand):.2f} m from the hand"
    client = next(iter(node.app.server.get_clients().values()))
    assert wait_for(lambda: np.linalg.norm(client.camera.look_at - look) < 0.01, 20.0), f"the tab was not re-aimed: {client.camera.look_at} vs {look}, initial {node.app.server.initial_camera.look_at}"
    table = np.array([140, 115, 89], float)  # the MJCF's table top

    def hand_patch() -> tuple[np.ndarray, tuple[float, float], tuple[int, int]]:
        img = np.asarray(Image.open(io.BytesIO(canvas_png(page))).convert("RGB")).astype(float)
        h, w = img.shape[:2]
        x, y = _project(client.camera.position, client.camera.look_at, client.camera.fov, hand, (w, h))
        r = max(6, int(0.04 * h))
        return img[max(0, int(y) - r):int(y) + r, max(0, int(x) - r):int(x) + r].reshape(-1, 3), (x, y), (w, h)

    # The client fades the scene in, slower on a loaded machine (SwiftShader draws on the CPU): look again until the
    # hand is opaque there, for up to 20 s; a hand drawn in the table's colour never passes.
    deadline = time.monotonic() + 20.0
    while True:
        patch, (x, y), (w, h) = hand_patch()
        if np.linalg.norm(patch.mean(axis=0) - table) > 30 or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    assert 0.1 * w < x < 0.75 * w and 0.1 * h < y < 0.9 * h, f"the hand projects to ({x:.0f}, {y:.0f}) of {w}×{h}"
    dark = patch.mean(axis=1) < 110  # the Allegro's links are dark grey (0.2 0.2 0.2 in its URDF)
    assert dark.mean() > 0.1, f"no dark hand pixels where the hand is: mean colour {patch.mean(axis=0).round()}"
    assert np.linalg.norm(patch.mean(axis=0) - table) > 30, "the hand's region has the table's colour"
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "console_meshes.png"))


def test_assist_toggle_goes_over_the_bus_and_changes_the_guided_source(rig, page):
    node, fake, _ = rig
    page.wait_for_selector("#dexgen-assist-banner", timeout=30000)
    assert wait_for(lambda: "passthrough" in node.app.scene.label(GHOST_GUIDED), 10.0), node.app.scene.label(
        GHOST_GUIDED)
    n = len(fake.configs)
    page.get_by_label("DexGen assist").check()
    msg = wait_for(lambda: next((m for m in fake.configs_since(n) if m["assist"]), None), 5.0)
    assert msg is not None, "clicking assist published no app_config with assist on"
    assert msg["extra"]["origin"] == node.origin
    # The stand-in controller now answers with assist on: the guided ghost's source changes, server and page.
    assert wait_for(lambda: node.app.scene.label(GHOST_GUIDED).startswith("DexGen-guided"), 5.0)
    page.get_by_text("DexGen-guided (α=1").first.wait_for(timeout=5000)
    assert page.locator("#dexgen-assist-banner").inner_text() == "DexGen assist ON"
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "console_assist_on.png"))


def test_second_tab_sees_and_changes_the_same_state(rig, page, second_tab):
    node, fake, _ = rig
    other = second_tab
    set_frozen(page, True)
    try:
        other.goto(node.url)
        other.wait_for_selector("#dexgen-assist-banner", timeout=120000)  # SwiftShader start-up on a loaded CPU
        assert wait_for(lambda: other.get_by_label("DexGen assist").is_checked(), 5.0)
        # A second tab is read-only until it takes control (issue 24.6).
        holder = node.app.control.holder
        other.locator("#dexgen-control[data-role=read-only]").wait_for(timeout=30000)
        other.get_by_role("button", name="Take control").dispatch_event("click")
        assert wait_for(lambda: node.app.control.holder != holder, 30.0), "Take control did not reach the server"
        other.locator("#dexgen-control[data-role=control]").wait_for(timeout=30000)
        n = len(fake.configs)
        other.get_by_label("DexGen assist").uncheck()
        assert wait_for(lambda: any(not m["assist"] for m in fake.configs_since(n)), 5.0)
        # A typed α beyond the range is clamped and the clamp is shown.
        box = guidance_box(other)
        box.fill("99")
        box.press("Enter")
        assert wait_for(lambda: node.app.panel.settings.guidance_strength == 10.0, 5.0)
        other.get_by_text("clamped to 10").first.wait_for(timeout=5000)
        assert wait_for(lambda: other.locator("#dexgen-alpha-in-force").get_attribute("data-alpha") == "10", 10.0)
        set_frozen(other, True)  # kept open (frozen) for the trial test
        set_frozen(page, False)
        assert wait_for(lambda: not page.get_by_label("DexGen assist").is_checked(), 10.0), "the first tab kept ON"
        assert wait_for(lambda: page.locator("#dexgen-alpha-in-force").get_attribute("data-alpha") == "10", 10.0)
        page.locator("#dexgen-control[data-role=read-only]").wait_for(timeout=10000)  # told another tab has control
    finally:
        set_frozen(page, False)


def test_a_trial_runs_from_the_page_and_a_second_tab_cannot_start_another(rig, page, second_tab):
    node, fake, _ = rig
    other = second_tab
    study = node.trials.study
    take_control(page)  # the tab test left the second tab in control
    # dispatch_event rather than click(): click waits for the button to sit still over two animation frames,
    # which takes seconds while SwiftShader renders on a loaded CPU; the React handler and the websocket are the same.
    page.get_by_role("button", name="Start trial").dispatch_event("click")
    assert wait_for(lambda: node.trials.running, 10.0), node.trial_panel.message
    status = node.trials.status()
    tid, label = status.trial_id, status.label
    assert label in ("A", "B")
    # Assist follows the (blinded) condition, through app_config like any setting.
    want = node.trials.assist_for(label)
    assert wait_for(lambda: any(m["assist"] is want for m in fake.configs[-5:]), 5.0)
    page.locator("#dexgen-trial-status[data-state=running]").wait_for(timeout=10000)
    set_frozen(page, True)
    try:
        if other.is_closed() or other.url != node.url + "/":
            other = rig[2].new_page(viewport=VIEWPORT)  # the tab test did not leave one (it failed or was skipped)
            other.goto(node.url)
        set_frozen(other, False)
        other.locator("#dexgen-trial-status[data-state=running]").wait_for(timeout=30000)
        other.get_by_role("button", name="Start trial").dispatch_event("click")  # read-only: refused
        other.get_by_text("start refused").first.wait_for(timeout=10000)
        assert "read-only" in node.trial_panel.message
        take_control(other)
        other.get_by_role("button", name="Start trial").dispatch_event("click")  # in control, but one is running
        assert wait_for(lambda: tid in node.trial_panel.message, 10.0), node.trial_panel.message
        assert node.trials.running and node.trials.status().trial_id == tid
        other.get_by_role("button", name="Stop trial").dispatch_event("click")
        assert wait_for(lambda: not node.trials.running, 10.0)
        other.locator("#dexgen-trial-status[data-state=idle]").wait_for(timeout=10000)
        ARTIFACTS.mkdir(exist_ok=True)
        other.screenshot(path=str(ARTIFACTS / "console_trial.png"))
    finally:
        other.close()  # the last test needs this page to be the only tab
        set_frozen(page, False)
    # The log row, and the trial's recording beside it that reads back with the robot's states in it.
    rows = [t for t in read_log(study.log_path).trials if t["trial_id"] == tid]
    assert len(rows) == 1 and rows[0]["outcome"] == "aborted" and rows[0]["end_reason"] == "stopped"
    assert rows[0]["label"] == label and rows[0]["settings"]["assist_mismatch"] is False
    rec = read_recording(study.dir / rows[0]["recording"])
    assert not rec.issues and rec.records[0].topic == keys.APP_CONFIG
    assert len(rec.messages(keys.ROBOT_STATE)) > 10 and rec.messages(keys.TRIAL_EVENT)


def test_closing_the_last_tab_holds_when_configured(rig, page):
    node, fake, _ = rig
    node.cfg.on_disconnect = "hold"
    n = len(fake.configs)
    page.close()
    msg = wait_for(lambda: next((m for m in fake.configs_since(n) if m["estop"]), None), 10.0)
    assert msg is not None, "closing the last tab did not publish an e-stop"
    assert node.app.panel.settings.estop is True
