"""The object's surface from its primitive geoms: area-weighted samples with outward normals, signed distance, projection."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.world.objects import GeomSpec, ObjectSpec

# MuJoCo's zaxis="1 0 0" (capsules/cylinders along the body x axis): the geom's local z becomes body x.
_ALONG_X = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
_INSIDE_EPS_M = 1e-6
_OUTWARD_STEP_M = 1e-5


@dataclass(frozen=True)
class SurfaceSamples:
    """Points on the surface and their unit outward normals, object frame, (N, 3) each."""

    points: np.ndarray
    normals: np.ndarray


class _Primitive:
    """One geom in its local frame (axis = local z), placed in the object frame by (pos, rot)."""

    def __init__(self, g: GeomSpec) -> None:
        self.type = g.type
        self.size = tuple(float(s) for s in g.size)
        self.pos = np.asarray(g.pos, dtype=float)
        self.rot = _ALONG_X if (g.along_x and g.type in ("capsule", "cylinder")) else np.eye(3)

    def area(self) -> float:
        s = self.size
        if self.type == "box":
            a, b, c = s[:3]
            return 8.0 * (a * b + b * c + a * c)
        if self.type == "sphere":
            return 4.0 * np.pi * s[0] ** 2
        r, h = s[:2]
        if self.type == "cylinder":
            return 2.0 * np.pi * r * 2.0 * h + 2.0 * np.pi * r**2
        if self.type == "capsule":
            return 2.0 * np.pi * r * 2.0 * h + 4.0 * np.pi * r**2
        raise ValueError(f"unknown geom type {self.type!r}")

    def sample_local(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        s = self.size
        if self.type == "box":
            half = np.array(s[:3])
            face_area = np.array([half[1] * half[2], half[0] * half[2], half[0] * half[1]])
            axis = rng.choice(3, size=n, p=face_area / face_area.sum())
            sign = rng.choice([-1.0, 1.0], size=n)
            pts = rng.uniform(-1.0, 1.0, size=(n, 3)) * half
            pts[np.arange(n), axis] = sign * half[axis]
            nrm = np.zeros((n, 3))
            nrm[np.arange(n), axis] = sign
            return pts, nrm
        if self.type == "sphere":
            nrm = _unit_vectors(n, rng)
            return s[0] * nrm, nrm
        r, h = s[:2]
        side = 2.0 * np.pi * r * 2.0 * h
        ends = (2.0 * np.pi * r**2) if self.type == "cylinder" else (4.0 * np.pi * r**2)
        on_side = rng.uniform(size=n) < side / (side + ends)
        theta = rng.uniform(0.0, 2.0 * np.pi, size=n)
        radial = np.stack([np.cos(theta), np.sin(theta), np.zeros(n)], axis=1)
        pts = r * radial + np.outer(rng.uniform(-h, h, size=n), [0.0, 0.0, 1.0])
        nrm = radial.copy()
        m = int(np.count_nonzero(~on_side))
        if self.type == "cylinder":  # flat caps: uniform on the disc (sqrt radius)
            sign = rng.choice([-1.0, 1.0], size=m)
            rho = r * np.sqrt(rng.uniform(size=m))
            cap = np.stack([rho * np.cos(theta[~on_side]), rho * np.sin(theta[~on_side]), sign * h], axis=1)
            pts[~on_side] = cap
            nrm[~on_side] = np.outer(sign, [0.0, 0.0, 1.0])
        else:  # capsule: the two hemispheres make one sphere, shifted to the end it faces
            u = _unit_vectors(m, rng)
            pts[~on_side] = r * u + np.outer(np.sign(u[:, 2]) * h, [0.0, 0.0, 1.0])
            nrm[~on_side] = u
        return pts, nrm

    def sdf_and_normal(self, p_obj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance (negative inside) and its gradient (outward unit normal) at object-frame points (N, 3)."""
        p = (p_obj - self.pos) @ self.rot  # local coordinates
        s = self.size
        if self.type == "sphere":
            d = np.linalg.norm(p, axis=1)
            return d - s[0], _safe_unit(p)
        if self.type == "capsule":
            r, h = s[:2]
            c = np.zeros_like(p)
            c[:, 2] = np.clip(p[:, 2], -h, h)
            v = p - c
            return np.linalg.norm(v, axis=1) - r, _safe_unit(v, fallback=_radial_fallback(p)) @ self.rot.T
        if self.type == "box":
            half = np.array(s[:3])
            q = np.abs(p) - half
            outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
            inside = np.minimum(q.max(axis=1), 0.0)
            sign = np.where(p >= 0, 1.0, -1.0)
            grad_out = np.maximum(q, 0.0) * sign
            grad_in = np.zeros_like(p)
            k = q.argmax(axis=1)
            grad_in[np.arange(len(p)), k] = sign[np.arange(len(p)), k]
            grad = np.where((q.max(axis=1) > 0)[:, None], _safe_unit(grad_out, fallback=grad_in), grad_in)
            return outside + inside, grad @ self.rot.T
        if self.type == "cylinder":
            r, h = s[:2]
            rho = np.linalg.norm(p[:, :2], axis=1)
            radial = np.zeros_like(p)
            radial[:, :2] = p[:, :2]
            radial = _safe_unit(radial, fallback=_radial_fallback(p))
            axial = np.outer(np.where(p[:, 2] >= 0, 1.0, -1.0), [0.0, 0.0, 1.0])
            dr, dz = rho - r, np.abs(p[:, 2]) - h
            both_out = (dr > 0) & (dz > 0)
            dist = np.where(both_out, np.hypot(np.maximum(dr, 0), np.maximum(dz, 0)), np.maximum(dr, dz))
            grad = np.where((dr >= dz)[:, None], radial, axial)
            corner = _safe_unit(dr[:, None] * radial + dz[:, None] * axial)
            grad = np.where(both_out[:, None], corner, grad)
            return dist, grad @ self.rot.T
        raise ValueError(f"unknown geom type {self.type!r}")


class ObjectSurface:
    """The union of an object's primitives: sampling, signed distance and closest-point projection, object frame."""

    def __init__(self, spec: ObjectSpec) -> None:
        self.spec = spec
        self.primitives = [_Primitive(g) for g in spec.geoms]
        self.areas = np.array([p.area() for p in self.primitives])
        # Characteristic size for torque terms and metrics: the bounding-box half-diagonal.
        self.radius_m = float(np.linalg.norm(spec.half_extents()))

    def sample(self, n: int, rng: np.random.Generator) -> SurfaceSamples:
        """n area-weighted points on the outer surface (points inside another geom of the union are redrawn)."""
        pts_out, nrm_out, have = [], [], 0
        while have < n:
            want = max(16, int((n - have) * 1.3))
            counts = rng.multinomial(want, self.areas / self.areas.sum())
            for prim, k in zip(self.primitives, counts):
                if k == 0:
                    continue
                p, nn = prim.sample_local(int(k), rng)
                p_obj, n_obj = p @ prim.rot.T + prim.pos, nn @ prim.rot.T
                # On the union's boundary, not buried in a neighbour nor on a face two geoms share (where a step
                # along the normal enters the neighbour).
                keep = (self.sdf(p_obj) > -_INSIDE_EPS_M) & (self.sdf(p_obj + _OUTWARD_STEP_M * n_obj) > 0.0)
                pts_out.append(p_obj[keep])
                nrm_out.append(n_obj[keep])
                have += int(keep.sum())
        points, normals = np.concatenate(pts_out), np.concatenate(nrm_out)
        order = rng.permutation(len(points))[:n]
        return SurfaceSamples(points[order], normals[order])

    def sdf(self, points: np.ndarray) -> np.ndarray:
        """Signed distance to the union (negative inside), (N,) for (N, 3) object-frame points."""
        return self.sdf_and_normal(points)[0]

    def sdf_and_normal(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance and outward normal of the nearest primitive (min over the union)."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        best_d = np.full(len(pts), np.inf)
        best_n = np.zeros_like(pts)
        for prim in self.primitives:
            d, nrm = prim.sdf_and_normal(pts)
            better = d < best_d
            best_d = np.where(better, d, best_d)
            best_n[better] = nrm[better]
        return best_d, best_n

    def project(self, points: np.ndarray) -> SurfaceSamples:
        """Closest surface points (of the nearest primitive) and their normals."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        d, nrm = self.sdf_and_normal(pts)
        return SurfaceSamples(pts - d[:, None] * nrm, nrm)


def _unit_vectors(n: int, rng: np.random.Generator) -> np.ndarray:
    return _safe_unit(rng.normal(size=(n, 3)))


def _radial_fallback(p: np.ndarray) -> np.ndarray:
    fb = np.zeros_like(p)
    fb[:, 0] = 1.0  # on the axis every radial direction is a gradient; pick local x
    return fb


def _safe_unit(v: np.ndarray, fallback: np.ndarray | None = None) -> np.ndarray:
    norm = np.linalg.norm(v, axis=1, keepdims=True)
    if fallback is None:
        fallback = np.tile([0.0, 0.0, 1.0], (len(v), 1))
    return np.where(norm > 1e-12, v / np.maximum(norm, 1e-12), fallback)
