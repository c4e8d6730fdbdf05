"""The glove sources by name: what each is, how the input node makes one, how the console's choice names it.

One table feeds the input node (`make`, following app_config), the CLI's `--input` choices and the console's Source
list. A new source is one class here (and its adapter in teleop_app/glove/); nothing else lists sources. The module
is light (the CLI lists the sources for --help): each `make` imports its adapter.
"""
from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # types only: the adapters are imported by `make`
    from teleop_app.glove.base import GloveSource
    from teleop_app.glove.camera import CameraConfig

# `cfg` below is the input node's InputNodeConfig (teleop_app.nodes.input imports this module, not the reverse).
InputNodeConfig = Any

# The synthetic script that operates on the robot's task scene: the evaluation's synthetic operator from the start
# grasp to the target grasp and back (teleop_app.tasks.operator.task_demo_glove), rebuilt at every reset.
TASK_SCRIPT = "task"
LIVE_HINT = (
    "a live glove is a device program: with this input node running it joins the rig and publishes on glove/live, "
    "which the input node relays while the console's source is live (run `python -m "
    "teleop_app.glove.example_client --seconds 0`; see recordings/FORMAT.md, 'Plugging in a real glove')"
)


class SourceKind:
    """One kind of glove source. `played` False: the input node makes nothing (a device program publishes, the node
    relays its frames); then `make` raises ValueError saying what to run."""

    name = ""
    summary = ""  # for the CLI's help
    played = True

    def choice(self, cfg: InputNodeConfig) -> str:
        """The configured choice within the kind, as one comparable name (a script, a recording, a camera)."""
        return ""

    def choice_from_extra(self, extra: dict[str, Any], cfg: InputNodeConfig) -> str:
        """The console's choice (app_config's extra), defaults from cfg."""
        return self.choice(cfg)

    def with_choice(self, cfg: InputNodeConfig, choice: str) -> InputNodeConfig:
        """cfg set to play `choice` of this kind from its start."""
        return dataclasses.replace(cfg, source=self.name)

    def make(self, cfg: InputNodeConfig) -> tuple[GloveSource, float]:
        """The source cfg names and its frame rate as played (Hz); ValueError / OSError when it cannot be made."""
        raise ValueError(f"input source {self.name!r} is not played by the input node")


class Synthetic(SourceKind):
    name, summary = "synthetic", "a synthetic operator performing a script (a gesture, a sample, the robot's task)"

    def choice(self, cfg):
        return cfg.script

    def choice_from_extra(self, extra, cfg):
        return str(extra.get("gesture") or cfg.script)

    def with_choice(self, cfg, choice):
        return dataclasses.replace(cfg, source=self.name, script=choice, start_s=0.0)

    def make(self, cfg):
        from teleop_app.glove.scripts import named_script  # deferred: the adapters are heavy (module doc)
        from teleop_app.glove.synthetic import SyntheticGloveConfig, SyntheticSource

        if cfg.script == TASK_SCRIPT:  # until the robot reports a task scene, the demo plays
            synth = SyntheticGloveConfig(seed=cfg.seed, rate_hz=cfg.rate_hz, source="synthetic:demo")
            return SyntheticSource(named_script("demo", loop=True), synth), cfg.rate_hz
        script = named_script(cfg.script, loop=cfg.loop, wrist_motion=cfg.wrist_motion or None)
        synth = SyntheticGloveConfig(seed=cfg.seed, rate_hz=cfg.rate_hz, source=f"synthetic:{cfg.script}")
        return SyntheticSource(script, synth), cfg.rate_hz


class Replay(SourceKind):
    name, summary = "replay", "a glove or scene recording (recordings/FORMAT.md), with the console's transport"

    def choice(self, cfg):
        return cfg.recording

    def choice_from_extra(self, extra, cfg):
        return str(extra.get("recording") or "")

    def with_choice(self, cfg, choice):
        return dataclasses.replace(cfg, source=self.name, recording=choice, start_s=0.0)

    def make(self, cfg):
        from teleop_app.glove.replay import ReplayConfig, ReplaySource  # deferred: the adapters are heavy (module doc)

        if not cfg.recording:
            raise ValueError("input source 'replay' needs a recording path (recording=...)")
        replay = ReplaySource.from_file(cfg.recording, cfg.root or None, ReplayConfig(speed=cfg.speed, loop=cfg.loop))
        if cfg.start_s:
            replay.seek(cfg.start_s)
        return replay, replay.played_rate_hz()


class Camera(SourceKind):
    name, summary = "camera", "hand tracking (MediaPipe) on a camera or a video file (docs/camera.md)"

    def choice(self, cfg):
        return camera_choice_name(cfg.camera)

    def choice_from_extra(self, extra, cfg):
        video, device, mirror = extra.get("camera_video"), extra.get("camera_device"), extra.get("camera_mirror")
        base = cfg.camera
        cam = dataclasses.replace(
            base,
            video=video if isinstance(video, str) else base.video,
            device=device if isinstance(device, int) and not isinstance(device, bool) and device >= 0 else base.device,
            mirror=mirror if isinstance(mirror, bool) else base.mirror)
        return camera_choice_name(cam)

    def with_choice(self, cfg, choice):
        return dataclasses.replace(cfg, source=self.name, camera=camera_from_choice(cfg.camera, choice))

    def make(self, cfg):
        from teleop_app.glove.camera import CameraSource  # deferred: the adapters are heavy (module doc)

        camera = CameraSource(cfg.camera)  # CameraError (an OSError) when the camera or video cannot be used
        return camera, camera.rate_hz


class Live(SourceKind):
    name, summary, played = "live", "a device program publishing on glove/live, relayed by the input node", False

    def make(self, cfg):
        raise ValueError(LIVE_HINT)


# The console's page has widgets per source (replay transport, camera folder, live hint): web.settings.INPUT_SOURCES
# names those it can show, and a test keeps it equal to this table.
GLOVE_SOURCES: dict[str, SourceKind] = {k.name: k for k in (Synthetic(), Replay(), Camera(), Live())}


def source_kind(name: str) -> SourceKind:
    try:
        return GLOVE_SOURCES[name]
    except KeyError:
        raise ValueError(f"unknown input source {name!r}; choose one of {tuple(GLOVE_SOURCES)}") from None


def played_sources() -> tuple[str, ...]:
    """The sources the input node plays itself (`dexgen node input --input`)."""
    return tuple(n for n, k in GLOVE_SOURCES.items() if k.played)


def console_sources() -> tuple[str, ...]:
    """The console's Source list, in the table's order."""
    return tuple(GLOVE_SOURCES)


def camera_choice_name(cam: CameraConfig) -> str:
    """The camera part of a source choice as one comparable name: `video=PATH` or `device=N`, then `,mirror`."""
    return (f"video={cam.video}" if cam.video else f"device={cam.device}") + (",mirror" if cam.mirror else "")


def camera_from_choice(base: CameraConfig, name: str) -> CameraConfig:
    """Inverse of camera_choice_name on top of `base` (tracking settings stay as configured)."""
    what, _, rest = name.partition("=")
    target, mirror = (rest[:-len(",mirror")], True) if rest.endswith(",mirror") else (rest, False)
    if what == "video":
        return dataclasses.replace(base, video=target, mirror=mirror)
    return dataclasses.replace(base, video="", device=int(target), mirror=mirror)
