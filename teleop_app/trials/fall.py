"""Automatic fall detection from `robot_state`: the object has left the hand (no grasp, and dropped or away) for a while."""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

GRASP_MIN_TIPS = 2


def grasped(contacts: Mapping[str, Any], min_tips: int = GRASP_MIN_TIPS) -> bool:
    """The grasp test: the object touches the palm or at least `min_tips` fingertips. Any other contact (the back
    of the hand, a finger's side) is not holding it. A robot that reports neither palm nor fingertip contacts is
    judged by its hand–object contact flag."""
    tips, palm = contacts.get("fingertip_contact"), contacts.get("palm_contact")
    if tips is None and palm is None:
        return bool(contacts.get("hand_object_contact", False))
    n_tips = sum(bool(t) for t in tips) if isinstance(tips, (list, tuple)) else 0
    return bool(palm) or n_tips >= min_tips


@dataclass
class FallDetectorConfig:
    """When an object counts as fallen; times are in the trial clock (robot sim time by default)."""

    # Not grasped (see `grasped`) for longer than this: shorter gaps are regrasps and contact flicker, not falls.
    out_of_hand_s: float = 0.3
    # The grasp test: palm contact or at least this many fingertips on the object.
    grasp_min_tips: int = GRASP_MIN_TIPS
    # "Away" from the hand: farther than this from the palm (contacts.palm_pos, when the robot reports it) or
    # from where the object last was while held. A dropped object has fallen 5 cm within ~0.1 s.
    away_m: float = 0.05
    # Resting on the table without hand contact is always "away" (the object was put down or dropped).
    table_counts_as_away: bool = True
    # Below this world height is "away" regardless of the rest (None = no floor check).
    min_z_m: float | None = None
    # Only an object that was held can fall: armed after this much continuous grasp off the table,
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
        # Whether the object was ever held (the grasp test, arm_after_contact_s off the table): a trial without
        # it never started the task ("no grasp"), whatever armed_at_start says.
        self.ever_held = False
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
        in_hand = grasped(contacts, self.cfg.grasp_min_tips)
        on_table = bool(contacts.get("object_on_table", False))
        if in_hand:
            self._lost_at = None
            self._held_pos = pos
            if not on_table:
                if self._held_since is None:
                    self._held_since = t_s
                if not self.ever_held and t_s - self._held_since >= self.cfg.arm_after_contact_s:
                    self.armed = self.ever_held = True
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
