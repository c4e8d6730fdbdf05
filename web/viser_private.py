"""The one module that reaches into viser's private API (viser 1.1.1); each function says why there is no public way.

Everything else in the project talks to viser through its public server, scene and GUI handles. When viser is
upgraded, this file is the list to check."""
from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import viser


def run_javascript(server: viser.ViserServer, source: str) -> None:
    """Run a script in every page, now and in tabs opened later. viser has no public call for it: its own plotly
    support sends a RunJavascriptMessage through the GUI's websocket interface, kept in the scene state."""
    from viser import _messages  # deferred: only the camera panel's key listener needs it

    server.gui._websock_interface.queue_message(_messages.RunJavascriptMessage(source=source))


def widget_dom_id(handle: Any) -> str:
    """The id of a GUI widget's element in the page (a browser test locates the widget by it); viser keeps it only on
    the handle's private state."""
    return str(handle._impl.uuid)


def _event(client_id: int | None, target: Any) -> SimpleNamespace:
    return SimpleNamespace(client_id=client_id, client=None, target=target)


def page_sets(handle: Any, value: Any, client_id: int | None = None) -> None:
    """A widget change as it arrives from tab `client_id`: the value set, then the widget's callbacks with that tab's
    id. A public `handle.value = x` is a server-side write: it runs the callbacks with no client (every tab's)."""
    handle._impl.value = value
    for cb in list(handle._impl.update_cb):
        cb(_event(client_id, handle))


def page_types(handle: Any, value: Any) -> None:
    """Text typed into a field of a form, not yet submitted: the value the page holds, no callbacks run (a public
    `handle.value = x` would run them, as a server-side write)."""
    handle._impl.value = value


def page_clicks(handle: Any, client_id: int | None = None) -> None:
    """A button click from tab `client_id` (viser's public API has no click with a client)."""
    for cb in list(handle._impl.update_cb):
        cb(_event(client_id, handle))


def page_submits(form: Any, client_id: int | None = None) -> None:
    """A form submitted from tab `client_id`; `form.submit()` is public but submits as the server (no tab)."""
    for cb in list(form._submit_cb):
        cb(_event(client_id, form))
