"""A scene recording's task start sent on app/config as the console's recording picker sends it, for the commands
that play a recording themselves: `dexgen replay FILE` and `dexgen run --input replay FILE`."""
from __future__ import annotations

import logging
import time

log = logging.getLogger("dexgen.replay")  # the replay's messages, from whichever command plays it


def recorded_scene_start(recording: str, root: str | None) -> dict:
    """The task start a recording's header carries; {} for none, for a file that cannot be read (the input node says
    what is wrong with it) and for an unusable start, which is warned about: the file then plays without it."""
    # deferred: they pull in mujoco, which importing this module does not need
    from teleop_app.recording import RecordingFormatError, RecordingReader, resolve_recording_path
    from teleop_app.recording.catalog import recorded_task_start

    try:
        reader = RecordingReader(resolve_recording_path(recording, root))
    except (RecordingFormatError, OSError, ValueError):
        return {}
    meta = reader.header.meta
    reader.close()
    start, why_not = recorded_task_start(meta)
    if why_not:
        log.warning("replay: %s %s: the robot keeps its scene", recording, why_not)
        return {}
    return start or {}


class RecordedScene:
    """Listens for the rig (the robot's heartbeat, the app_config in force) and sends one app_config as picking the
    recording in the console does: its task, object and `task_start`, and (not `join`) source replay and this
    recording, so the robot starts the task where the recording was made and the input node replays it from its
    start once the robot is there. The rest is the app_config heard on the bus (a console then shows and keeps it),
    or the defaults without a console."""

    def __init__(self, bus, recording: str, start: dict, *, speed: float, loop: bool, join: bool = False) -> None:
        # deferred: `dexgen --help` builds every subcommand's parser without loading its engine
        from teleop_app.bus import keys

        self.bus, self.recording, self.start = bus, recording, start
        self.speed, self.loop, self.join = speed, loop, join
        self._robot_hb = bus.latest(keys.health("robot"))
        self._config = bus.latest(keys.APP_CONFIG, restart_after_s=float("inf"))

    def heard(self, console: bool = True) -> bool:
        """The robot's heartbeat has come, and (`console`) an app_config too."""
        return self._robot_hb.get() is not None and (not console or self._config.get() is not None)

    def wait(self, listen_s: float) -> None:
        """Listen up to listen_s for the robot and the app_config in force."""
        deadline = time.monotonic() + listen_s
        while time.monotonic() < deadline and not self.heard():
            time.sleep(0.05)

    def send(self) -> str:
        """Send the app_config; what was started ("" when it could not be sent: warned about, the robot keeps its
        scene)."""
        import dataclasses
        import os
        import uuid

        # deferred: `dexgen --help` builds every subcommand's parser without loading its engine
        from teleop_app.bus import keys
        from web.settings import ConsoleSettings

        start, current = self.start, self._config.get()
        settings = (ConsoleSettings.from_app_config(current) if current is not None
                    else ConsoleSettings(replay_speed=self.speed, replay_loop=self.loop))
        picked = dict(task=str(start["task"]), object_name=str(start["object_name"]), task_start=start)
        if not self.join:  # with --join the console's source stays live: the rig's input node relays these frames
            picked.update(input_source="replay", recording=self.recording)
        settings = dataclasses.replace(settings, **picked)
        origin = f"replay:{os.getpid()}:{uuid.uuid4().hex[:8]}"
        if self.bus.publisher(keys.APP_CONFIG).publish(**settings.app_config_fields(origin)) is None:
            log.warning("replay: the task start of %s could not be sent on %s (see the bus's log): the robot keeps "
                        "its scene", self.recording, keys.APP_CONFIG)
            return ""
        scene = (f"task {start['task']} from its recorded start (grasp {start['start_index']} -> "
                 f"{start['target_index']})")
        log.info("replay: %s is a scene recording: %s sent on %s, as picking it in the console does%s%s",
                 self.recording, scene, keys.APP_CONFIG,
                 "" if current is not None else " (no console's app_config heard: the other settings are the defaults)",
                 "" if self._robot_hb.get() is not None else "; no robot heartbeat heard yet")
        return scene
