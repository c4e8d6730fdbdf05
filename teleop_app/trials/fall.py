"""Automatic fall detection from `robot_state`: the object has left the hand (no contact, and dropped or away) for a while."""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np


@dataclass
class FallDetectorConfig:
    """When an object counts as fallen; times are in the trial clock (robot sim time by default)."""

    # No hand–object contact for longer than this: shorter gaps are regrasps and contact flicker, not falls.
    out_of_hand_s: float = 0.3
    # "Away" from the hand: farther than this from the palm (contacts.palm_pos, when the robot reports it) or
    # from where the object last was while held. A dropped object has fallen 5 cm within ~0.1 s.
    away_m: float = 0.05
    # Resting on the table without hand contact is always "away" (the object was put down or dropped).
    table_counts_as_away: bool = True
    # Below this world height is "away" regardless of the rest (None = no floor check).
    min_z_m: float | None = None
    # Only an object that was held can fall: armed after this much continuous hand contact off the table,
    # so a trial that starts with the object on the table (a grasp task) does not "fall" before the grasp.
    arm_after_contact_s: float = 0.2
    armed_at_start: bool = False

    def __post_init__(self) -> None:
        if self.out_of_hand_s < 0 or self.away_m <= 0 or self.arm_after_contact_s < 0:
            raise ValueError("need out_of_hand_s >= 0, away_m > 0 and arm_after_contact_s >= 0")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> FallDetectorConfig:
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown fall detector keys: {sorted(unknown)}")
        return cls(**d)


@dataclass(frozen=True)
class FallEvent:
    """A confirmed fall: `t_s` is when the hand lost the object (onset), `detected_t_s` when it was confirmed."""

    t_s: float
    detected_t_s: float
    reason: str  # on_table | away | below_min_z
    object_pos: tuple[float, float, float]


class FallDetector:
    """Feed robot states in time order with `update(state, t_s)`; returns a FallEvent once, when a fall is confirmed."""

    def __init__(self, cfg: FallDetectorConfig | None = None) -> None:
        self.cfg = cfg or FallDetectorConfig()
        self.reset()

    def reset(self) -> None:
        self.armed = self.cfg.armed_at_start
        self.fall: FallEvent | None = None
        self._held_since: float | None = None
        self._lost_at: float | None = None  # first sample without hand contact of the current gap
        self._held_pos: np.ndarray | None = None  # object position at the last sample in the hand

    def update(self, state: Mapping[str, Any], t_s: float) -> FallEvent | None:
        """Process one robot_state message at trial time t_s; a FallEvent the first time a fall is confirmed."""
        if self.fall is not None:
            return None
        contacts = state.get("contacts") or {}
        pos = np.asarray(state["object_pos"], dtype=np.float64)
        in_hand = bool(contacts.get("hand_object_contact", False))
        on_table = bool(contacts.get("object_on_table", False))
        if in_hand:
            self._lost_at = None
            self._held_pos = pos
            if not on_table:
                if self._held_since is None:
                    self._held_since = t_s
                if not self.armed and t_s - self._held_since >= self.cfg.arm_after_contact_s:
                    self.armed = True
            else:
                self._held_since = None
            return None
        self._held_since = None
        if not self.armed:
            return None
        if self._lost_at is None:
            self._lost_at = t_s
        if t_s - self._lost_at < self.cfg.out_of_hand_s:
            return None
        reason = self._away_reason(pos, on_table, contacts)
        if reason is None:
            return None
        self.fall = FallEvent(self._lost_at, t_s, reason, (float(pos[0]), float(pos[1]), float(pos[2])))
        return self.fall

    def _away_reason(self, pos: np.ndarray, on_table: bool, contacts: Mapping[str, Any]) -> str | None:
        if on_table and self.cfg.table_counts_as_away:
            return "on_table"
        if self.cfg.min_z_m is not None and pos[2] < self.cfg.min_z_m:
            return "below_min_z"
        palm = contacts.get("palm_pos")
        ref = np.asarray(palm, dtype=np.float64) if palm is not None and len(palm) == 3 else self._held_pos
        if ref is not None and float(np.linalg.norm(pos - ref)) > self.cfg.away_m:
            return "away"
        return None
