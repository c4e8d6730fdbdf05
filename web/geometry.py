"""Unit primitive meshes (box, sphere, cylinder), the building blocks the scene batches."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TriMesh:
    """Vertices (V, 3) float32 and triangle faces (F, 3) uint32 of one unit primitive."""

    vertices: np.ndarray
    faces: np.ndarray


def unit_box() -> TriMesh:
    """Cube of edge 1 centred at the origin; scale by the full edge lengths (2 × MuJoCo's half-sizes)."""
    v = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)], dtype=np.float32)
    # Vertex index = 4x + 2y + z with x, y, z in {0, 1}; each quad is wound counter-clockwise seen from outside.
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = [[a, b, c] for a, b, c, _ in quads] + [[a, c, d] for a, _, c, d in quads]
    return TriMesh(v, np.asarray(faces, dtype=np.uint32))


def unit_sphere(rings: int = 10, segments: int = 16) -> TriMesh:
    """UV sphere of radius 1; a few hundred triangles are plenty for fingertips seen from half a metre."""
    verts = [[0.0, 0.0, 1.0]]
    for i in range(1, rings):
        theta = np.pi * i / rings
        for j in range(segments):
            phi = 2 * np.pi * j / segments
            verts.append([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
    verts.append([0.0, 0.0, -1.0])
    bottom = len(verts) - 1
    faces = []
    for j in range(segments):
        faces.append([0, 1 + j, 1 + (j + 1) % segments])
    for i in range(rings - 2):
        a0, b0 = 1 + i * segments, 1 + (i + 1) * segments
        for j in range(segments):
            j1 = (j + 1) % segments
            faces.append([a0 + j, b0 + j, b0 + j1])
            faces.append([a0 + j, b0 + j1, a0 + j1])
    last = 1 + (rings - 2) * segments
    for j in range(segments):
        faces.append([last + j, bottom, last + (j + 1) % segments])
    return TriMesh(np.asarray(verts, dtype=np.float32), np.asarray(faces, dtype=np.uint32))


def unit_cylinder(segments: int = 20) -> TriMesh:
    """Cylinder of radius 1 and height 1 along z, centred at the origin, with both caps."""
    ang = 2 * np.pi * np.arange(segments) / segments
    ring = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    top = np.hstack([ring, np.full((segments, 1), 0.5)])
    bot = np.hstack([ring, np.full((segments, 1), -0.5)])
    verts = np.vstack([top, bot, [[0, 0, 0.5], [0, 0, -0.5]]]).astype(np.float32)
    ct, cb = 2 * segments, 2 * segments + 1
    faces = []
    for j in range(segments):
        j1 = (j + 1) % segments
        faces += [[j, segments + j, segments + j1], [j, segments + j1, j1]]  # side
        faces += [[ct, j, j1], [cb, segments + j1, segments + j]]  # caps
    return TriMesh(verts, np.asarray(faces, dtype=np.uint32))


def instance_rgb(rgb: np.ndarray) -> np.ndarray:
    """Per-instance colours for Viser's batched meshes: (N, 3) uint8 sRGB → the values that display as that sRGB.

    three.js takes an instance colour as linear light and encodes it to sRGB on output, where a mesh's single
    colour is decoded from sRGB first; sent as they are, instance colours come out far paler (the table's brown
    (140, 115, 89) showed as (220, 215, 209)): the washed-out view of issue 25.1.
    """
    c = np.asarray(rgb, np.float64) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return np.clip(np.round(lin * 255.0), 0, 255).astype(np.uint8)
