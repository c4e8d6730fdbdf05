"""The operator console page: one Viser server holding the scene, the panels and the plots, fed plain message dicts."""
from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np
import viser

from controller.world import PALM_UP_QUAT
from controller.world.world import DEFAULT_WRIST_POS
from web.access import TOKEN_PARAM, AccessPolicy, guarded_viser_server
from web.control import ControlArbiter, ControlConfig
from web.loading import LoadingBanner, loading_text
from web.panels import ControlPanel, NodeStatusRow, PanelConfig, RecordingEntry, StatusPanel, estop_banner_text
from web.plots import HoldTimer, LivePlots, PlotConfig, correction_size_mm
from web.scene import GHOST_GUIDED, GHOST_TELEOP, RobotPose, SceneView, SceneViewConfig
from web.settings import ConsoleSettings

log = logging.getLogger(__name__)

Message = Mapping[str, Any]


@dataclass
class ConsoleAppConfig:
    """Where the page is served and how it looks."""

    host: str = "127.0.0.1"  # loopback by default: the console controls a robot, so it is not offered to the LAN
    port: int = 8080
    # Access token every request must carry (web.access): required to bind beyond loopback; None = no token.
    token: str | None = None
    hosts: tuple[str, ...] = ()  # further names/addresses the console is reached by (beyond loopback)
    scene: SceneViewConfig = field(default_factory=SceneViewConfig)
    panel: PanelConfig = field(default_factory=PanelConfig)
    plots: PlotConfig = field(default_factory=PlotConfig)
    control: ControlConfig = field(default_factory=ControlConfig)  # one tab controls the settings (web.control)
    # Hand base pose for a model whose hand floats (mocap wrist) when no teleop command says where the wrist is.
    default_hand_base_pos: tuple[float, ...] = tuple(DEFAULT_WRIST_POS)
    default_hand_base_quat: tuple[float, ...] = tuple(PALM_UP_QUAT)
    # Framed on the hand and its object as the default task starts them (palm up at ≈ (0.45, 0, 0.6), the cube on
    # it), 0.5 m away from the front right and above; the look-at point sits a few cm to the right of the hand, so
    # the hand shows left of the centre, clear of the control panel on the page's right.
    camera_position: tuple[float, float, float] = (0.78, -0.27, 0.78)
    camera_look_at: tuple[float, float, float] = (0.49, 0.03, 0.62)
    # On the robot's first state the view is aimed at wherever its hand and object really are: the look-at point
    # `camera_look_shift` from their centre, the camera `camera_position − camera_look_at` from it (as above).
    camera_look_shift: tuple[float, float, float] = (0.025, 0.045, 0.0)
    # Lighting: Viser's default lights plus a hemisphere light (sky white, ground grey) that lifts the shadowed sides.
    # An environment map lights more evenly but costs a browser without a GPU (SwiftShader) 8× the CPU per frame
    # (measured: docs/console.md), so it is opt-in. (The washed-out first view of issue 25.1 was the instance colours:
    # web.geometry.instance_rgb.)
    hemisphere_intensity: float = 1.2
    environment_map: str | None = None  # e.g. "studio"
    environment_intensity: float = 0.35
    background_intensity: float = 0.0  # > 0 (with an environment map): it as the background, this bright
    background_blurriness: float = 0.8


def ghost_labels(settings: ConsoleSettings, teleop: Message | None, action: Message | None) -> tuple[str, str]:
    """Texts of the two ghost labels: where each ghost's joint targets come from right now."""
    teleop_text = "raw teleop command" if teleop is not None else "raw teleop: no command"
    if action is None:
        guided = "DexGen: no controller"
        if settings.assist:
            guided += " (assist ON: robot holds)"
    elif action.get("assist"):
        guided = (f"DexGen-guided (α={float(action['guidance_strength']):g}, {int(action['ddim_steps'])} steps, "
                  f"{float(action['latency_ms']):.0f} ms)")
    else:
        guided = "controller passthrough (assist OFF)"
    return teleop_text, guided


def task_target(state: Message) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The task's target grasp from robot state's scene (object pos, quat in the hand frame, hand q); None = no task."""
    scene = state.get("scene") or {}
    try:
        t = (np.asarray(scene["target_object_pos"], float), np.asarray(scene["target_object_quat"], float),
             np.asarray(scene["target_hand_q"], float))
    except (KeyError, TypeError, ValueError):
        return None
    if t[0].shape != (3,) or t[1].shape != (4,) or t[2].shape != (16,) or not all(np.isfinite(x).all() for x in t):
        return None
    return t


class ConsoleApp:
    """Scene + controls + plots on one Viser server; the caller feeds it the newest fresh messages (None = none/stale)."""

    def __init__(
        self,
        cfg: ConsoleAppConfig,
        model_factory: Callable[[str], mujoco.MjModel],
        on_settings: Callable[[ConsoleSettings], None],
        *,
        object_name: str = "cube_large",
        list_recordings: Callable[[], list[RecordingEntry]] = lambda: [],
        initial_settings: ConsoleSettings | None = None,
        on_clients_changed: Callable[[int], None] | None = None,
    ) -> None:
        self.cfg = cfg
        self._model_factory = model_factory
        self._on_clients_changed = on_clients_changed
        # Refuses a non-loopback host without a token before anything is bound.
        self.access = AccessPolicy(cfg.host, cfg.token, tuple(cfg.hosts))
        with guarded_viser_server(self.access):
            self.server = viser.ViserServer(host=cfg.host, port=cfg.port, label="DexGen Teleop", verbose=False)
        if cfg.port and self.server.get_port() != cfg.port:
            log.warning("console: port %d is taken; serving on %d instead", cfg.port, self.server.get_port())
        self.loading = LoadingBanner(self.server)  # first in the panel: a page opened while meshes load says so
        self.server.scene.configure_default_lights(enabled=True, cast_shadow=cfg.scene.shadows)
        self.server.scene.configure_environment_map(
            cfg.environment_map, background=cfg.background_intensity > 0, background_intensity=cfg.background_intensity,
            background_blurriness=cfg.background_blurriness, environment_intensity=cfg.environment_intensity)
        if cfg.hemisphere_intensity > 0:
            self.server.scene.add_light_hemisphere("/lights/hemisphere", sky_color=(255, 255, 255),
                                                   ground_color=(90, 90, 96), intensity=cfg.hemisphere_intensity)
        self.server.scene.configure_fog(near=10.0, far=50.0, enabled=False)
        self.server.initial_camera.up = (0.0, 0.0, 1.0)
        self.server.initial_camera.position = cfg.camera_position
        self.server.initial_camera.look_at = cfg.camera_look_at
        self.object_name = object_name
        self._bad_objects: set[str] = set()
        self.scene = SceneView(self.server, model_factory(object_name), cfg.scene)
        self.loading.show(loading_text(None))
        self.server.gui.add_markdown("## DexGen Teleop")
        self.control = ControlArbiter(cfg.control)
        self.panel = ControlPanel(self.server, cfg.panel, on_settings, list_recordings, initial_settings,
                                  legend_html=self.scene.legend_html(), may_edit=self.control.may_edit,
                                  on_refused=self.control.refused, on_estop=self.control.estop_from)
        # Each tab's control banner sits just under the e-stop banner, above the shortcuts.
        self.control.gui_order = (self.panel.estop_banner.order + self.panel.shortcuts.order) / 2.0
        self.status = StatusPanel(self.server)
        self.plots = LivePlots(self.server, cfg.plots)
        self._hold = HoldTimer()
        self._last_state_seq: int | None = None
        self._last_action_seq: int | None = None
        self._frame_times: deque[float] = deque(maxlen=120)
        # (time, robot's stale_holds, its holds per reason code) over the last minute
        self._holds: deque[tuple[float, int, dict[str, int]]] = deque()
        self._lock = threading.Lock()
        self._clients = 0
        self._camera_framed = False
        self._aimed: set[int] = set()  # tabs whose camera has been aimed at the hand
        self.camera_aim = (np.asarray(cfg.camera_position), np.asarray(cfg.camera_look_at))  # position, look-at
        self.server.on_client_connect(self._client_connected)
        self.server.on_client_disconnect(self._client_disconnected)

    @property
    def url(self) -> str:
        """The address to open, with the access token if there is one (like Jupyter's)."""
        host = self.server.get_host()
        url = f"http://{'127.0.0.1' if host in ('0.0.0.0', '') else host}:{self.server.get_port()}"
        return f"{url}/?{TOKEN_PARAM}={self.cfg.token}" if self.cfg.token else url

    # ---- clients ----------------------------------------------------------------------------------
    def _client_connected(self, client: viser.ClientHandle) -> None:
        with self._lock:
            self._clients += 1
            n = self._clients
        log.info("console: browser connected (client %d, %d open)", client.client_id, n)
        if self._on_clients_changed is not None:
            self._on_clients_changed(n)
        self._arbitrate(self.control.connect, client)

    def _client_disconnected(self, client: viser.ClientHandle) -> None:
        with self._lock:
            self._clients = max(0, self._clients - 1)
            n = self._clients
        log.info("console: browser disconnected (client %d, %d open)", client.client_id, n)
        if self._on_clients_changed is not None:  # first: the disconnect policy (an e-stop) must not wait on banners
            self._on_clients_changed(n)
        self._arbitrate(self.control.disconnect, client.client_id)

    @staticmethod
    def _arbitrate(action: Callable[[Any], None], arg: Any) -> None:
        try:
            action(arg)
        except Exception:  # noqa: BLE001 - a tab's banner must never stop the disconnect policy or the page
            log.exception("console: tab arbitration failed")

    @property
    def clients(self) -> int:
        with self._lock:
            return self._clients

    # ---- per frame --------------------------------------------------------------------------------
    def _ensure_object(self, name: str) -> None:
        """Load another object's model when the robot reports one (the only time meshes are rebuilt)."""
        if name == self.object_name or name in self._bad_objects:
            return
        try:
            model = self._model_factory(name)
        except (ValueError, KeyError) as exc:
            log.warning("console: cannot show object %r (%s); keeping %r", name, exc, self.object_name)
            self._bad_objects.add(name)
            return
        log.info("console: object changed %r -> %r; rebuilding the scene", self.object_name, name)
        self.scene.set_model(model)
        self.object_name = name

    def _robot_pose(self, state: Message, teleop: Message | None) -> RobotPose:
        # A mocap-wrist hand is drawn where the robot says it is; the operator's command is only a fallback for
        # robots that do not report it (the wrist lags the command, and holds it on e-stop).
        if state.get("hand_base_pos") is not None and state.get("hand_base_quat") is not None:
            base_pos, base_quat = state["hand_base_pos"], state["hand_base_quat"]
        elif teleop is not None:
            base_pos, base_quat = teleop["wrist_pos"], teleop["wrist_quat"]
        else:
            base_pos = np.asarray(self.cfg.default_hand_base_pos)
            base_quat = np.asarray(self.cfg.default_hand_base_quat)
        return RobotPose(
            hand_q=state["hand_q"], arm_q=state.get("arm_q"),
            object_pos=state.get("object_pos"), object_quat=state.get("object_quat"),
            hand_base_pos=base_pos, hand_base_quat=base_quat,
        )

    def frame(self, state: Message | None, teleop: Message | None, action: Message | None,
              now_s: float | None = None) -> bool:
        """Show one frame from the newest fresh messages; False (nothing drawn) until there is robot state."""
        now_s = time.time() if now_s is None else now_s
        settings = self.panel.settings
        teleop_label, guided_label = ghost_labels(settings, teleop, action)
        self.scene.set_label(GHOST_TELEOP, teleop_label)
        self.scene.set_label(GHOST_GUIDED, guided_label)
        self.panel.set_estop_banner(estop_banner_text(settings.estop, state))
        executing = "—" if state is None else str(state.get("command_source", "?"))
        self.panel.set_ghost_sources(
            f"**Guided ghost:** {guided_label}  \n**Teleop ghost:** {teleop_label}  \n"
            f"**Robot executes:** {executing} · assist setting {'ON' if settings.assist else 'OFF'}")
        self._plot(state, action, now_s)
        self.loading.show(loading_text(state))
        if state is None:
            return False
        self._count_holds(state.get("stale_holds"), (state.get("safety") or {}).get("stale_causes"), now_s)
        if state.get("object_name"):
            self._ensure_object(str(state["object_name"]))
        self.scene.update(
            self._robot_pose(state, teleop),
            teleop_q=None if teleop is None else teleop["hand_q_target"],
            guided_q=None if action is None else action["hand_q_target"],
            keypoints=state.get("keypoints"),
            input_offsets=None if action is None else action["input_offsets"],
            guided_offsets=None if action is None else action["keypoint_offsets"],
            target=task_target(state),
        )
        if not self._camera_framed:
            self._frame_camera(state)
        self._aim_tabs()
        self._frame_times.append(time.monotonic())
        return True

    @property
    def camera_framed(self) -> bool:
        """The default view has been aimed at the hand (on the first robot state)."""
        return self._camera_framed

    def _frame_camera(self, state: Message) -> None:
        """Once, on the first robot state: aim the default view, and every tab already open, at the hand and its
        object (when the object is within 30 cm of the hand), so the first view shows them, not the table. Later
        the operator's own camera is left alone."""
        self._camera_framed = True
        centre = self.scene.hand_centre()
        obj = state.get("object_pos")
        if obj is not None and np.isfinite(obj).all() and np.linalg.norm(np.asarray(obj) - centre) < 0.3:
            centre = (centre + np.asarray(obj, float)) / 2
        look = centre + np.asarray(self.cfg.camera_look_shift)
        pos = look + np.asarray(self.cfg.camera_position) - np.asarray(self.cfg.camera_look_at)
        self.camera_aim = (pos, look)
        self.server.initial_camera.position, self.server.initial_camera.look_at = pos, look

    def _aim_tabs(self) -> None:
        """Aim each tab once, as soon as it has reported its camera (Viser's camera handle asserts before that): a
        tab opened before the first robot state got the old initial view, and one opened later may have reported
        its camera before the aimed initial view reached it."""
        if not self._camera_framed:
            return
        pos, look = self.camera_aim
        for cid, client in self.server.get_clients().items():
            if cid in self._aimed:
                continue
            try:
                client.camera.position = pos  # moves look_at along; set look_at after it (Viser's rule)
                client.camera.look_at = look
            except AssertionError:
                continue  # no camera report from this tab yet: next frame
            self._aimed.add(cid)

    def _count_holds(self, total: Any, causes: Any, now_s: float) -> None:
        """Samples of the robot's stale-hold counters (all, and per reason code) over the last minute, shown (and
        warned about) in the panel with the robot's own words for each reason."""
        if not isinstance(total, int) or isinstance(total, bool):
            return
        causes = causes if isinstance(causes, Mapping) else {}
        per_code = {str(c): int(v.get("holds", 0)) for c, v in causes.items() if isinstance(v, Mapping)}
        h = self._holds
        if h and total < h[-1][1]:
            h.clear()  # the robot restarted: its counter starts over
        h.append((now_s, total, per_code))
        while len(h) > 1 and h[1][0] <= now_s - 60.0:
            h.popleft()
        first = h[0][2]
        minute = {c: n - first.get(c, 0) for c, n in per_code.items() if n - first.get(c, 0) > 0}
        self.panel.set_stale_holds(total, total - h[0][1], minute, causes)

    def _plot(self, state: Message | None, action: Message | None, now_s: float) -> None:
        if state is not None and state.get("seq") != self._last_state_seq:
            self._last_state_seq = state.get("seq")
            contacts = state.get("contacts") or {}
            # The robot's grasp test (palm or fingertips) when it reports one; any hand contact otherwise.
            grasp = contacts.get("grasped", contacts.get("hand_object_contact"))
            held = bool(grasp) and not bool(contacts.get("object_on_table"))
            self.plots.push(now_s, hold_s=self._hold.update(float(state.get("sim_time_s", now_s)), held))
        if action is not None and action.get("seq") != self._last_action_seq:
            self._last_action_seq = action.get("seq")
            try:
                corr = correction_size_mm(action["keypoint_offsets"], action["input_offsets"])
            except ValueError:
                corr = None
            self.plots.push(now_s, correction_mm=corr, latency_ms=float(action["latency_ms"]))
        self.plots.refresh()

    @property
    def fps(self) -> float:
        """Scene frames per second over the last ~120 frames (what the page receives)."""
        t = self._frame_times
        if len(t) < 2 or t[-1] - t[0] <= 0:
            return 0.0
        if time.monotonic() - t[-1] > 1.0:  # no fresh state for a second: not rendering
            return 0.0
        return (len(t) - 1) / (t[-1] - t[0])

    def apply_settings(self, settings: ConsoleSettings) -> None:
        self.panel.apply(settings)

    def update_status(self, rows: list[NodeStatusRow], warning: str = "") -> None:
        """The node table and its status line; `warning` (e.g. a stopped recording) goes first on that line."""
        line = (f"console: {self.fps:.0f} scene fps · {self.clients} browser tab(s), {self.control.summary()} · "
                f"{self.url}")
        self.status.update(rows, f"{warning}  \n{line}" if warning else line)

    def close(self) -> None:
        self.server.stop()
