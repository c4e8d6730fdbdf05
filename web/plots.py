"""Live uPlot charts of hold time, correction size ‖Δx_guided − Δx_input‖ and controller latency, over a rolling window."""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
import viser


def correction_size_mm(keypoint_offsets: np.ndarray, input_offsets: np.ndarray) -> float:
    """‖Δx_guided − Δx_input‖ over the whole (T, K, 3) plan, in millimetres (how far DexGen moved the command)."""
    a = np.asarray(keypoint_offsets, float)
    b = np.asarray(input_offsets, float)
    if a.shape != b.shape:
        raise ValueError(f"offset shapes differ: {a.shape} vs {b.shape}")
    return float(np.linalg.norm(a - b) * 1e3)


class HoldTimer:
    """Seconds the object has been held without a break: resets to 0 whenever `held` is False."""

    def __init__(self) -> None:
        self._since: float | None = None

    def update(self, t_s: float, held: bool) -> float:
        if not held:
            self._since = None
            return 0.0
        if self._since is None or t_s < self._since:  # t going back: a reset of the simulation
            self._since = t_s
        return t_s - self._since


@dataclass
class PlotConfig:
    window_s: float = 30.0
    max_points: int = 600  # per chart: enough for 20 Hz over the window without growing the websocket traffic
    height_px: int = 110


class _Series:
    def __init__(self, maxlen: int) -> None:
        self.t: deque[float] = deque(maxlen=maxlen)
        self.y: deque[float] = deque(maxlen=maxlen)
        self.dirty = False


class LivePlots:
    """Three rolling charts; `push` records samples (any thread), `refresh` sends what changed (the render loop)."""

    CHARTS: tuple[tuple[str, str, str], ...] = (
        ("hold_s", "hold time (s)", "#2f9e44"),
        ("correction_mm", "correction ‖Δx_guided − Δx_input‖ (mm)", "#1e6eff"),
        ("latency_ms", "controller latency (ms)", "#e8590c"),
    )

    def __init__(self, server: viser.ViserServer, cfg: PlotConfig | None = None, label: str = "Plots") -> None:
        self.cfg = cfg or PlotConfig()
        self._series = {key: _Series(self.cfg.max_points) for key, _, _ in self.CHARTS}
        self.handles: dict[str, viser.GuiUplotHandle] = {}
        with server.gui.add_folder(label):
            for key, title, color in self.CHARTS:
                empty = (np.zeros(1), np.zeros(1))
                self.handles[key] = server.gui.add_uplot(
                    empty,
                    ({"label": "t (s)"}, {"label": title, "stroke": color, "width": 2}),
                    title=title, height=self.cfg.height_px,
                    scales={"x": {"time": False, "auto": True}, "y": {"auto": True}},
                    legend={"show": False},
                )

    def push(self, t_s: float, **values: float | None) -> None:
        """Add samples at time t_s, e.g. push(t, hold_s=1.2, latency_ms=None); None and non-finite are skipped."""
        for key, v in values.items():
            s = self._series.get(key)
            if s is None:
                raise KeyError(f"no chart {key!r}; charts: {list(self._series)}")
            if v is None or not np.isfinite(v):
                continue
            s.t.append(float(t_s))
            s.y.append(float(v))
            s.dirty = True

    def latest(self, key: str) -> float | None:
        s = self._series[key]
        return s.y[-1] if s.y else None

    def refresh(self) -> None:
        """Send every chart that got samples since the last refresh, trimmed to the window."""
        for key, s in self._series.items():
            if not s.dirty:
                continue
            t = np.fromiter(s.t, float)
            y = np.fromiter(s.y, float)
            keep = t >= t[-1] - self.cfg.window_s
            # The x axis is seconds before now, so the newest sample sits at 0 and the chart reads like a scope.
            self.handles[key].data = (t[keep] - t[-1], y[keep])
            s.dirty = False
