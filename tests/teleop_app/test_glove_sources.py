"""The glove sources are one table (issue 27): it feeds the input node, the CLI's choices and the console's list, and a
new source is one entry there, played by the input node through the GloveSource interface alone."""
import argparse
import dataclasses

import numpy as np

from teleop_app.bus import MemoryBus, keys
from teleop_app.commands import node as node_cmd
from teleop_app.commands import run as run_cmd
from teleop_app.glove.base import GloveSource
from teleop_app.glove.frame import GloveFrame
from teleop_app.glove_sources import GLOVE_SOURCES, SourceKind, console_sources, played_sources
from teleop_app.nodes.input import InputNode, InputNodeConfig
from web.settings import INPUT_SOURCES


def _usage(add_arguments) -> str:
    p = argparse.ArgumentParser()
    add_arguments(p)
    return p.format_usage()


def test_the_cli_and_the_console_list_the_table():
    assert set(GLOVE_SOURCES) == set(INPUT_SOURCES)  # the page has widgets for every source
    assert console_sources() == tuple(GLOVE_SOURCES)
    assert "--input {" + ",".join((*GLOVE_SOURCES, "scripted")) + "}" in _usage(run_cmd.add_arguments)
    assert "--input {" + ",".join(played_sources()) + "}" in _usage(node_cmd.add_arguments)
    assert "live" not in played_sources()  # a device program publishes; the node relays


class _Metronome(GloveSource):
    """A source the node has never heard of: a frame per call, a transport that only counts, a picture flag."""

    def __init__(self, rate_hz: float) -> None:
        self.rate_hz, self.seq, self.transports = rate_hz, 0, []

    def next_frame(self, now_s: float) -> GloveFrame | None:
        self.seq += 1
        return GloveFrame(now_s, self.seq, "metronome", np.zeros((21, 3)), np.zeros(3), np.array([1.0, 0, 0, 0]))

    def describe(self) -> str:
        return f"metronome at {self.rate_hz:g} Hz"

    def follow_transport(self, extra, now_s):
        self.transports.append(extra.get("replay_speed"))
        return "ticking"


class _MetronomeKind(SourceKind):
    name, summary = "metronome", "a test source"

    def choice(self, cfg):
        return cfg.script

    def make(self, cfg):
        return _Metronome(cfg.rate_hz), cfg.rate_hz


def test_a_new_source_is_one_table_entry(monkeypatch):
    monkeypatch.setitem(GLOVE_SOURCES, "metronome", _MetronomeKind())
    bus = MemoryBus()
    node = InputNode(InputNodeConfig(source="synthetic", script="open", heartbeat_hz=0, follow_config=False), bus)
    assert node.status.startswith("ok: synthetic script 'open'")
    bus.put(keys.APP_CONFIG, {"input_source": "metronome", "extra": {"replay_speed": 2.0}})
    node.follow_config(bus.last_received(keys.APP_CONFIG), 0.0)
    assert node.kind == "metronome" and isinstance(node.source, _Metronome)
    assert node.source.transports == [2.0]  # the node drives any source's transport
    assert node.status == "ok: metronome at 60 Hz, ticking"


def test_a_source_that_stops_delivering_is_an_error_in_the_status():
    node = InputNode(InputNodeConfig(source="synthetic", script="open", heartbeat_hz=0, follow_config=False), MemoryBus())
    assert node.status.startswith("ok")
    node.source.error = "camera 3 opened but delivered no frame"
    assert node.status == "error: camera 3 opened but delivered no frame"
    assert dataclasses.is_dataclass(InputNodeConfig)
