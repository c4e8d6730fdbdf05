"""The console's settings across restarts: adopt what the bus already says, else restore a recent save, else the
configured defaults; every change saved atomically."""
from __future__ import annotations

import dataclasses
import json
import logging
import time
from pathlib import Path

from teleop_app.bus import keys
from teleop_app.trials.study import current_task_name
from web import ConsoleSettings

log = logging.getLogger(__name__)


class SettingsStore:
    """Settings saved to `state_file` ("" = never saved) and restored when younger than `restore_within_s`."""

    def __init__(self, state_file: str, restore_within_s: float, defaults: ConsoleSettings) -> None:
        self.path = Path(state_file) if state_file else None
        self.restore_within_s = restore_within_s
        self.defaults = defaults

    def initial(self, bus, adopt_wait_s: float) -> ConsoleSettings:
        """An app_config already on the bus wins (waited for adopt_wait_s), then a recent save, then the defaults."""
        seen = bus.latest(keys.APP_CONFIG, restart_after_s=float("inf"))
        deadline = time.monotonic() + adopt_wait_s
        while time.monotonic() < deadline and seen.get() is None:
            time.sleep(0.02)
        msg = seen.get()
        seen.close()
        if msg is not None:
            log.info("console: adopting the app_config already on the bus")
            return ConsoleSettings.from_app_config(msg, base=self.defaults)
        restored = self.restore()
        return restored if restored is not None else dataclasses.replace(self.defaults)

    def restore(self) -> ConsoleSettings | None:
        path = self.path
        if path is None or not path.is_file():
            return None
        try:
            if time.time() - path.stat().st_mtime > self.restore_within_s:
                return None
            data = json.loads(path.read_text())
            s = ConsoleSettings.from_app_config(data, base=self.defaults)
            s.task = current_task_name(s.task)  # saved under the old task names
        except (OSError, ValueError, TypeError, AttributeError) as exc:
            log.warning("console: ignoring unreadable saved settings %s: %s", path, exc)
            return None
        log.info("console: restored the settings saved %.0f s ago in %s", time.time() - path.stat().st_mtime, path)
        return s

    def save(self, s: ConsoleSettings) -> None:
        if self.path is None:
            return
        path = self.path
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps(s.app_config_fields()))
            tmp.replace(path)  # atomic: a crash mid-write never leaves half a file to restore
        except OSError as exc:
            log.warning("console: cannot save settings to %s: %s", path, exc)
