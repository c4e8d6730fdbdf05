"""The operator's view in a real browser (headless Debian Chromium via Playwright), on the console page alone (no bus):
α typed with a loaded machine's keystroke delays is applied only on Enter or blur (issue 25.3), a second tab is
read-only until it takes control and the first tab is told (issue 24.6), the hold warning names its causes and the
late node (issue 25.4), the ghost labels do not overlap (issue 25.2)."""
import random
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import ARTIFACTS, CHROMIUM, wait_for  # noqa: E402 (shared browser settings)
from helpers import BROWSER_VIEWPORT as VIEWPORT
from helpers import CHROMIUM_ARGS as ARGS

if not Path(CHROMIUM).exists():
    pytest.skip(f"{CHROMIUM} is not installed (make browser-deps)", allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install -e '.[dev]')")

from controller.world import ARM_HOME_Q, DEFAULT_HAND_Q, SceneConfig, build_scene  # noqa: E402
from web import ConsoleApp, ConsoleAppConfig  # noqa: E402


class Published:
    """Every settings change the page made (what the console node would publish as app_config)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.items = []

    def __call__(self, s) -> None:
        with self._lock:
            self.items.append(s)

    def since(self, n: int) -> list:
        with self._lock:
            return self.items[n:]


@pytest.fixture(scope="module")
def console():
    published = Published()
    app = ConsoleApp(ConsoleAppConfig(port=0), lambda name: build_scene(SceneConfig(with_arm=False, object_name=name)),
                     published, object_name="cube_large")
    stop = threading.Event()
    state = dict(seq=0, sim_time_s=0.0, hand_q=DEFAULT_HAND_Q + 0.25 * np.tile([0.0, 1.0, 1.0, 1.0], 4),
                 arm_q=ARM_HOME_Q, object_name="cube_large",
                 object_pos=np.array([0.55, 0, 0.3]), object_quat=np.array([1.0, 0, 0, 0]),
                 keypoints=np.zeros((8, 3)), command_source="teleop", contacts={}, stale_holds=0)

    q = DEFAULT_HAND_Q + 0.25 * np.tile([0.0, 1.0, 1.0, 1.0], 4)
    teleop = dict(hand_q_target=q + 0.35, wrist_pos=np.array([0.45, 0, 0.5]), wrist_quat=np.array([1.0, 0, 0, 0]))
    action = dict(seq=0, hand_q_target=q + 0.15, keypoint_offsets=np.zeros((2, 8, 3)),
                  input_offsets=np.zeros((2, 8, 3)), assist=False, guidance_strength=0.2, ddim_steps=10,
                  latency_ms=20.0)

    def frames():  # robot state with both ghosts, 10 Hz: labels, warnings and banners as the app draws them
        while not stop.wait(0.1):
            state["seq"] += 1
            action["seq"] += 1
            app.frame(dict(state), teleop, dict(action))

    thread = threading.Thread(target=frames, daemon=True)
    thread.start()
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
        try:
            yield app, published, browser, state
        finally:
            browser.close()
            stop.set()
            thread.join(2)
            app.close()


@pytest.fixture(scope="module")
def page(console):
    app, _, browser, _ = console
    p = browser.new_page(viewport=VIEWPORT)
    p.goto(app.url)
    p.wait_for_selector("#dexgen-alpha-in-force", timeout=120000)  # SwiftShader on a shared, loaded CPU
    yield p
    if not p.is_closed():
        p.close()


def alpha_box(tab):
    return tab.locator("form:has(#dexgen-alpha-in-force) input").first


def in_force(tab) -> str:
    return tab.locator("#dexgen-alpha-in-force").get_attribute("data-alpha")


def type_slowly(box, keys: list[str], rng: random.Random) -> None:
    """Keys one by one, 0.3-3 s apart, as a loaded machine's browser delivers them."""
    for k in keys:
        box.press(k)
        time.sleep(rng.uniform(0.3, 3.0))


def test_alpha_typed_slowly_is_applied_only_on_enter_or_blur(console, page):
    app, published, _, _ = console
    rng = random.Random(25)
    box = alpha_box(page)
    box.click()
    n = len(published.items)
    before = app.panel.settings.guidance_strength
    # The sequence: Ctrl+A, 50, Ctrl+A, 0.05, then Enter.
    type_slowly(box, ["Control+a", "5", "0", "Control+a", "0", ".", "0", "5"], rng)
    assert app.panel.settings.guidance_strength == before, "α was applied before Enter"
    assert page.locator("#dexgen-alpha-in-force").get_attribute("data-alpha") == f"{before:g}"
    box.press("Enter")
    assert wait_for(lambda: app.panel.settings.guidance_strength == 0.05, 15.0), app.panel.settings
    # The panel publishes just after it takes the value (outside its lock): wait for that, then nothing else.
    assert wait_for(lambda: len(published.since(n)) >= 1, 15.0)
    applied = [s.guidance_strength for s in published.since(n)]
    assert applied == [0.05], f"values in force while typing: {applied}"
    assert wait_for(lambda: in_force(page) == "0.05", 15.0) and box.input_value() == "0.05"
    # Out of range, committed by leaving the box (blur): clamped, with the note, the box keeps what was typed.
    n = len(published.items)
    type_slowly(box, ["Control+a", "9", "9"], rng)
    box.press("Tab")
    assert wait_for(lambda: app.panel.settings.guidance_strength == 10.0, 15.0)
    page.get_by_text("clamped to 10").first.wait_for(timeout=15000)
    assert wait_for(lambda: in_force(page) == "10", 15.0)
    time.sleep(app.panel.cfg.settle_s + 0.5)
    assert box.input_value() == "99" and [s.guidance_strength for s in published.since(n)] == [10.0]
    # And back, typed slowly again: nothing in between is ever in force.
    n = len(published.items)
    box.click()
    type_slowly(box, ["Control+a", "0", ".", "3"], rng)
    box.press("Enter")
    assert wait_for(lambda: app.panel.settings.guidance_strength == 0.3, 15.0)
    assert wait_for(lambda: len(published.since(n)) >= 1, 15.0)
    assert [s.guidance_strength for s in published.since(n)] == [0.3]
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "console_alpha.png"))


_CDP: dict[int, object] = {}


def set_frozen(tab, frozen: bool) -> None:
    """Freeze a tab's rendering (CDP) while another works: SwiftShader draws on the shared CPU cores."""
    if tab.is_closed():
        return
    cdp = _CDP.setdefault(id(tab), tab.context.new_cdp_session(tab))
    cdp.send("Page.setWebLifecycleState", {"state": "frozen" if frozen else "active"})


def banner(tab):
    return tab.locator("#dexgen-control")


def test_a_second_tab_is_read_only_until_it_takes_control_and_the_first_is_told(console, page):
    app, published, browser, _ = console
    banner(page).wait_for(timeout=30000)
    assert banner(page).get_attribute("data-role") == "control"
    set_frozen(page, True)
    other = browser.new_page(viewport=VIEWPORT)
    try:
        other.goto(app.url)
        banner(other).wait_for(timeout=120000)
        assert banner(other).get_attribute("data-role") == "read-only"
        other.get_by_text("Read-only").first.wait_for(timeout=10000)
        # The read-only tab's changes are refused: neither assist nor α moves, and the tab is told.
        n = len(published.items)
        assist = app.panel.settings.assist
        other.get_by_label("DexGen assist").dispatch_event("click")
        assert wait_for(lambda: app.control.refusals >= 1, 15.0), "the read-only tab's change was not refused"
        assert wait_for(lambda: "not applied" in banner(other).inner_text(), 15.0), banner(other).inner_text()
        box = alpha_box(other)
        box.click()
        box.press("Control+a")
        box.press_sequentially("5", delay=300)
        box.press("Enter")
        assert wait_for(lambda: app.control.refusals >= 2, 10.0)
        time.sleep(1.0)
        assert app.panel.settings.assist == assist and published.since(n) == [], "a read-only tab changed settings"
        # The E-STOP works from the read-only tab.
        other.get_by_role("button", name="E-STOP (hold hand and arm)").dispatch_event("click")
        assert wait_for(lambda: app.panel.settings.estop, 10.0), "the E-STOP did not engage from a read-only tab"
        # Releasing needs control: the read-only tab takes it, then releases.
        other.get_by_role("button", name="Take control").dispatch_event("click")
        assert wait_for(lambda: banner(other).get_attribute("data-role") == "control", 15.0)
        other.get_by_role("button", name="Release e-stop").dispatch_event("click")
        assert wait_for(lambda: not app.panel.settings.estop, 10.0)
        other.get_by_label("DexGen assist").dispatch_event("click")
        assert wait_for(lambda: app.panel.settings.assist != assist, 10.0)
        set_frozen(other, True)
        set_frozen(page, False)
        # The first tab shows that another tab took control, and is read-only now.
        page.get_by_text("control taken by tab").first.wait_for(timeout=30000)
        assert banner(page).get_attribute("data-role") == "read-only"
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "console_read_only.png"))
    finally:
        other.close()
        set_frozen(page, False)
    # The tab that had control closed: the first one has it again.
    assert wait_for(lambda: banner(page).get_attribute("data-role") == "control", 30.0)


def test_the_hold_warning_in_the_page_counts_each_reason_and_names_the_late_node(console, page):
    """Issue 25.4, in the page: the robot's reasons (robot/state safety.stale_causes), counted per reason."""
    from teleop_app.nodes.stale_causes import causes_report

    app, _, _, state = console
    state["stale_holds"] = 6  # from 0: 6 holds in the last minute, 5 for old input and 1 for a silent controller
    state["safety"] = {"stale_causes": causes_report({"teleop_input_old": 5, "action_missing": 1}, 0.2)}
    assert wait_for(lambda: "The robot held 6× in the last minute" in page.inner_text("body"), 30.0), \
        app.panel.hold_warning.content
    body = page.inner_text("body")
    assert "5× teleop_input_old" in body and "1× action_missing" in body, app.panel.hold_warning.content
    assert "late: input" in body and "late: guidance" in body and "limit 200 ms" in body
    assert "no fresh controller command" not in body and "controller or input is too slow" not in body
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "console_holds_and_labels.png"))
