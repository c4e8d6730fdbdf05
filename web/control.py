"""Console arbitration: one browser tab at a time controls the settings; the others are read-only until they take
control, and every tab says which one has it, so two tabs never fight over α or the e-stop release silently.

All tabs share Viser's server-side widgets, so a read-only tab's edit cannot be disabled in that tab alone: it is
refused where it arrives (the panel puts the widgets back to the settings in force) and that tab is told why. The
E-STOP engages from any tab (safety); everything else, the release included, needs control.
"""
from __future__ import annotations

import html
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import viser

log = logging.getLogger(__name__)

CONTROL_ID = "dexgen-control"


@dataclass
class ControlConfig:
    """Whether tabs are arbitrated; off, every tab edits (last writer wins, as before issue 24.6)."""

    enabled: bool = True


@dataclass
class _Tab:
    client: viser.ClientHandle
    banner: Any
    take: Any
    note: str = ""


class ControlArbiter:
    """Which connected tab (Viser client id) holds control; per-tab banners and a "Take control" button.

    `may_edit(client_id)` is the panels' gate: True for the holder, and for changes that come from no tab (the bus,
    the trial logic, tests: client_id None)."""

    def __init__(self, cfg: ControlConfig | None = None, on_change: Callable[[int | None], None] | None = None) -> None:
        self.cfg = cfg or ControlConfig()
        self._on_change = on_change
        self._lock = threading.RLock()
        self._tabs: dict[int, _Tab] = {}  # in connection order
        self.holder: int | None = None
        self.gui_order: float | None = None  # where the banner goes in each tab's panel (None: at the end)
        self.refusals = 0
        self.other_consoles: tuple[str, ...] = ()  # other console processes heard on the bus (their origins)

    # ---- tabs ---------------------------------------------------------------------------------------
    def connect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            order = self.gui_order
            banner = client.gui.add_html("", order=order)
            take = client.gui.add_button("Take control", color="blue", visible=False,
                                         order=None if order is None else order + 0.001,
                                         hint="Control the settings from this tab (the other tab becomes read-only)")
            take.on_click(lambda e: self.take(e.client_id))
            self._tabs[client.client_id] = _Tab(client, banner, take)
            if self.holder is None:
                self.holder = client.client_id
                log.info("console: tab %d has control", client.client_id)
            self._show_all()
        self._changed()

    def disconnect(self, client_id: int) -> None:
        with self._lock:
            self._tabs.pop(client_id, None)
            if self.holder != client_id:
                self._show_all()
                return
            self.holder = next(iter(self._tabs), None)  # the longest-connected tab left takes over
            if self.holder is not None:
                self._tabs[self.holder].note = f"tab #{client_id}, which had control, closed"
                log.info("console: tab %d closed; tab %d has control", client_id, self.holder)
            self._show_all()
        self._changed()

    def take(self, client_id: int | None) -> None:
        """Give control to a tab; the tab that had it is told who took it and when."""
        with self._lock:
            if client_id is None or client_id not in self._tabs or client_id == self.holder:
                return
            old, self.holder = self.holder, client_id
            if old is not None and old in self._tabs:
                self._tabs[old].note = f"⚠️ control taken by tab #{client_id} at {time.strftime('%H:%M:%S')}"
            self._tabs[client_id].note = ""
            log.info("console: tab %d took control from tab %s", client_id, old)
            self._show_all()
        self._changed()

    # ---- the panels' gate ---------------------------------------------------------------------------
    def may_edit(self, client_id: int | None) -> bool:
        if not self.cfg.enabled or client_id is None:
            return True
        with self._lock:
            return self.holder is None or client_id == self.holder

    def refused(self, client_id: int | None) -> None:
        """A read-only tab tried to change a setting: tell that tab (the panel has put the widgets back)."""
        with self._lock:
            self.refusals += 1
            tab = self._tabs.get(client_id) if client_id is not None else None
            if tab is None:
                return
            tab.note = (f"⚠️ not applied: this tab is read-only (tab #{self.holder} has control); "
                        "press Take control first")
            self._show(client_id, tab)

    def estop_from(self, client_id: int | None) -> None:
        """An E-STOP pressed in a tab (any tab may): the other tabs are told which one, so it is never silent."""
        if client_id is None:
            return
        with self._lock:
            when = time.strftime("%H:%M:%S")
            for cid, tab in self._tabs.items():
                if cid != client_id:
                    tab.note = f"E-STOP engaged from tab #{client_id} at {when}"
                    self._show(cid, tab)

    def set_other_consoles(self, origins: list[str]) -> None:
        """Other consoles publishing settings on this rig (they are not this page's tabs): every tab says so."""
        with self._lock:
            if tuple(origins) == self.other_consoles:
                return
            if origins:
                log.warning("console: another console publishes settings on this rig: %s", ", ".join(origins))
            self.other_consoles = tuple(origins)
            self._show_all()

    def tab(self, client_id: int) -> _Tab:
        """One connected tab's control widgets (its banner, its take-control button); KeyError if not connected."""
        with self._lock:
            return self._tabs[client_id]

    @property
    def tabs(self) -> list[int]:
        with self._lock:
            return list(self._tabs)

    def summary(self) -> str:
        """One line for the node table: tabs and who holds control."""
        with self._lock:
            if not self._tabs:
                return "no tab has control"
            return f"control: tab #{self.holder}" + (f", {len(self._tabs) - 1} read-only" if len(self._tabs) > 1
                                                      else "")

    # ---- banners ------------------------------------------------------------------------------------
    def _changed(self) -> None:
        if self._on_change is not None:
            self._on_change(self.holder)

    def _show_all(self) -> None:
        for cid, tab in self._tabs.items():
            self._show(cid, tab)

    def _show(self, client_id: int, tab: _Tab) -> None:
        content = control_html(client_id, self.holder, [c for c in self._tabs if c != client_id], tab.note,
                               self.cfg.enabled, self.other_consoles)
        if tab.banner.content != content:
            tab.banner.content = content
        want = self.cfg.enabled and client_id != self.holder
        if tab.take.visible != want:
            tab.take.visible = want


def control_html(me: int, holder: int | None, others: list[int], note: str = "", enabled: bool = True,
                 other_consoles: tuple[str, ...] = ()) -> str:
    """A tab's control banner (id CONTROL_ID, data-role control | read-only, data-holder = the holder's tab)."""
    if not enabled:
        role, colour = "control", "#777"
        text = "every tab may change the settings (arbitration off)"
    elif me == holder:
        role, colour = "control", "#1e8e3e"
        text = f"<b>This tab (#{me}) has control</b> of the settings"
    else:
        role, colour = "read-only", "#b06000"
        text = (f"<b>Read-only</b>: tab #{holder} has control of the settings. The E-STOP works from here; "
                "to change anything else, take control")
    if others:
        text += f". Also open: {', '.join(f'tab #{c}' for c in others)}"
        if me == holder:
            text += " (read-only)"
    if note:
        text += f"<br>{html.escape(note)}"
    if other_consoles:
        text += (f"<br>⚠️ <b>another console</b> publishes settings on this rig ({html.escape(', '.join(other_consoles))}"
                 "): its changes apply here too")
    return (f'<div id="{CONTROL_ID}" data-role="{role}" data-me="{me}" data-holder="{holder}" '
            f'style="border-left:4px solid {colour};padding:2px 6px;font-size:0.9em">{text}</div>')


__all__ = ["CONTROL_ID", "ControlArbiter", "ControlConfig", "control_html"]
