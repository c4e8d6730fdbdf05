"""The table and the object set (primitives and tool-like multi-geom bodies), selectable by name."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .transforms import fmt

OBJECT_BODY = "object"
OBJECT_JOINT = "object/freejoint"
TABLE_BODY = "table"
TABLE_TOP_GEOM = "table/top"
OBJECT_FRICTION = (1.0, 0.005, 0.0001)


@dataclass(frozen=True)
class GeomSpec:
    """One primitive; capsules and cylinders lie along the body x axis when `along_x`."""

    type: str  # box | sphere | capsule | cylinder
    size: tuple[float, ...]  # MuJoCo sizes: box half-extents, sphere r, capsule/cylinder (r, half-length)
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    along_x: bool = False
    rgba: tuple[float, float, float, float] = (0.8, 0.3, 0.2, 1.0)

    def volume(self) -> float:
        s = self.size
        if self.type == "box":
            return 8 * s[0] * s[1] * s[2]
        if self.type == "sphere":
            return 4 / 3 * np.pi * s[0] ** 3
        if self.type == "cylinder":
            return np.pi * s[0] ** 2 * 2 * s[1]
        if self.type == "capsule":
            return np.pi * s[0] ** 2 * 2 * s[1] + 4 / 3 * np.pi * s[0] ** 3
        raise ValueError(f"unknown geom type {self.type!r}")

    def half_extents(self) -> np.ndarray:
        """Axis-aligned half-extents in the body frame (about the geom's own centre)."""
        s = self.size
        if self.type == "box":
            return np.array(s[:3])
        if self.type == "sphere":
            return np.full(3, s[0])
        length = s[1] + (s[0] if self.type == "capsule" else 0.0)
        return np.array([length, s[0], s[0]]) if self.along_x else np.array([s[0], s[0], length])


@dataclass(frozen=True)
class ObjectSpec:
    """A free rigid body made of primitives; `mass_kg` is split over the geoms by volume."""

    name: str
    mass_kg: float
    geoms: tuple[GeomSpec, ...]
    description: str = ""
    tags: tuple[str, ...] = field(default=())

    def half_extents(self) -> np.ndarray:
        """Half-extents of the body-frame bounding box (about the body origin)."""
        hi = np.max([np.abs(g.pos) + g.half_extents() for g in self.geoms], axis=0)
        return hi

    def resting_height(self) -> float:
        """Height of the body origin above a support it rests on, body z up."""
        return float(max(g.half_extents()[2] - g.pos[2] for g in self.geoms))


def _box(hx, hy, hz, **kw) -> GeomSpec:
    return GeomSpec("box", (hx, hy, hz), **kw)


_WOOD = (0.7, 0.5, 0.3, 1.0)
_METAL = (0.6, 0.6, 0.65, 1.0)
_PLASTIC = (0.2, 0.4, 0.9, 1.0)
_CLEAR = (0.85, 0.9, 0.95, 1.0)

OBJECTS: dict[str, ObjectSpec] = {
    spec.name: spec
    for spec in (
        ObjectSpec("cube_large", 0.12, (_box(0.035, 0.035, 0.035),), "7 cm cube"),
        ObjectSpec("cube_small", 0.05, (_box(0.02, 0.02, 0.02),), "4 cm cube"),
        ObjectSpec("ball", 0.08, (GeomSpec("sphere", (0.035,)),), "7 cm ball"),
        ObjectSpec("cylinder", 0.10, (GeomSpec("cylinder", (0.03, 0.04)),), "6 cm diameter, 8 cm tall"),
        ObjectSpec("long_box", 0.10, (_box(0.06, 0.02, 0.02),), "12 × 4 × 4 cm"),
        ObjectSpec(
            "pen",
            0.03,
            (
                GeomSpec("capsule", (0.0065, 0.065), along_x=True, rgba=_PLASTIC),
                GeomSpec("cylinder", (0.0075, 0.015), pos=(-0.05, 0, 0), along_x=True, rgba=_METAL),  # cap
                _box(0.012, 0.0015, 0.002, pos=(-0.045, 0, 0.0085), rgba=_METAL),  # clip
            ),
            "14 cm pen with cap and clip",
        ),
        ObjectSpec(
            "screwdriver",
            0.12,
            (
                GeomSpec("cylinder", (0.016, 0.045), pos=(-0.045, 0, 0), along_x=True, rgba=_PLASTIC),  # handle
                GeomSpec("cylinder", (0.0035, 0.04), pos=(0.04, 0, 0), along_x=True, rgba=_METAL),  # shaft
                _box(0.004, 0.0035, 0.0012, pos=(0.084, 0, 0), rgba=_METAL),  # flat blade
            ),
            "9 cm handle, 8 cm shaft",
        ),
        ObjectSpec(
            "syringe",
            0.05,
            (
                GeomSpec("cylinder", (0.011, 0.045), along_x=True, rgba=_CLEAR),  # barrel
                _box(0.003, 0.02, 0.006, pos=(-0.045, 0, 0), rgba=_CLEAR),  # finger flange
                GeomSpec("cylinder", (0.004, 0.025), pos=(-0.07, 0, 0), along_x=True, rgba=_PLASTIC),  # plunger rod
                GeomSpec("cylinder", (0.013, 0.002), pos=(-0.097, 0, 0), along_x=True, rgba=_PLASTIC),  # thumb pad
                GeomSpec("cylinder", (0.0015, 0.015), pos=(0.06, 0, 0), along_x=True, rgba=_METAL),  # needle
            ),
            "9 cm barrel, plunger and needle",
        ),
        # Held out of training: new sizes and shapes for evaluation.
        ObjectSpec("cube_medium", 0.09, (_box(0.0275, 0.0275, 0.0275),), "5.5 cm cube"),
        ObjectSpec("capsule", 0.07, (GeomSpec("capsule", (0.02, 0.03), along_x=True),), "4 cm diameter, 10 cm long"),
        ObjectSpec("box_flat", 0.08, (_box(0.04, 0.03, 0.0125),), "8 × 6 × 2.5 cm"),
    )
}
HELD_OUT_OBJECTS: tuple[str, ...] = ("cube_medium", "capsule", "box_flat")
TRAIN_OBJECTS: tuple[str, ...] = tuple(n for n in OBJECTS if n not in HELD_OUT_OBJECTS)


def get_object(name: str) -> ObjectSpec:
    """The object spec called `name` (ValueError lists the known names)."""
    try:
        return OBJECTS[name]
    except KeyError:
        raise ValueError(f"unknown object {name!r}; known: {sorted(OBJECTS)}") from None


def object_body_xml(spec: ObjectSpec, pos=(0.0, 0.0, 0.5), indent: str = "    ") -> str:
    """A free body for `spec`; geom masses are proportional to volume so the total is `spec.mass_kg`."""
    volumes = np.array([g.volume() for g in spec.geoms])
    masses = spec.mass_kg * volumes / volumes.sum()
    lines = [f'{indent}<body name="{OBJECT_BODY}" pos="{fmt(pos)}">', f'{indent}  <freejoint name="{OBJECT_JOINT}"/>']
    for i, (g, mass) in enumerate(zip(spec.geoms, masses)):
        orient = ' zaxis="1 0 0"' if g.along_x and g.type in ("capsule", "cylinder") else ""
        lines.append(
            f'{indent}  <geom name="object/geom{i}" type="{g.type}" size="{fmt(g.size)}" pos="{fmt(g.pos)}"{orient} '
            f'mass="{mass:.10g}" friction="{fmt(OBJECT_FRICTION)}" condim="4" rgba="{fmt(g.rgba)}"/>'
        )
    lines.append(f"{indent}</body>")
    return "\n".join(lines)


@dataclass(frozen=True)
class TableSpec:
    """A static table: top centre position and size."""

    center_xy: tuple[float, float] = (0.55, 0.0)
    top_height_m: float = 0.25
    half_size_xy: tuple[float, float] = (0.3, 0.4)
    thickness_m: float = 0.04

    def top_center(self) -> np.ndarray:
        return np.array([*self.center_xy, self.top_height_m])


def table_body_xml(table: TableSpec, indent: str = "    ") -> str:
    """Table top and four legs (legs are visual only)."""
    cx, cy = table.center_xy
    hx, hy = table.half_size_xy
    top_z = table.top_height_m - table.thickness_m / 2
    lines = [
        f'{indent}<body name="{TABLE_BODY}" pos="{cx} {cy} 0">',
        f'{indent}  <geom name="{TABLE_TOP_GEOM}" type="box" size="{hx} {hy} {table.thickness_m / 2}" pos="0 0 {top_z}" '
        f'friction="0.8 0.005 0.0001" rgba="0.55 0.45 0.35 1"/>',
    ]
    leg_h = (table.top_height_m - table.thickness_m) / 2
    for sx in (-1, 1):
        for sy in (-1, 1):
            lines.append(
                f'{indent}  <geom type="box" size="0.02 0.02 {leg_h}" pos="{sx * (hx - 0.03)} {sy * (hy - 0.03)} {leg_h}" '
                f'contype="0" conaffinity="0" rgba="0.45 0.35 0.25 1"/>'
            )
    lines.append(f"{indent}</body>")
    return "\n".join(lines)
