"""Synthetic point clouds with known boxes, for the tests of the box fit (``rmdata.scene.fit.part_from_points``): clouds
built in the object's own frame (x = longest edge, y = middle, z = shortest), placed by a rotation and a centre, and
what a camera sees of them (only the surface turned toward it, sampled by projected area, with depth noise along the
line of sight). Expected values come from these constructions, never from the code under test."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def box_volume_grid(l, w, h, n=(21, 13, 7)):
    """A regular grid filling the box, corners included (so the extents are exact)."""
    xs, ys, zs = (np.linspace(-s / 2, s / 2, k) for s, k in zip((l, w, h), n, strict=True))
    return np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), -1).reshape(-1, 3)


def box_surface_random(l, w, h, n, rng):
    """Uniform random samples on the six faces (area weighted), plus the eight corners."""
    half = np.array([l, w, h]) / 2
    areas = np.array([w * h, w * h, l * h, l * h, l * w, l * w])
    face = rng.choice(6, size=n, p=areas / areas.sum())
    pts = rng.uniform(-half, half, size=(n, 3))
    axis, sign = face // 2, np.where(face % 2 == 0, 1.0, -1.0)
    pts[np.arange(n), axis] = sign * half[axis]
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    return np.vstack([pts, corners])


def box_volume_random(l, w, h, n, rng):
    return rng.uniform(-0.5, 0.5, size=(n, 3)) * np.array([l, w, h])


def cylinder_surface(length, radius, n, rng):
    """Side and caps of a cylinder whose axis is local x."""
    t = rng.uniform(0, 2 * np.pi, n)
    x = rng.uniform(-length / 2, length / 2, n)
    side = np.stack([x, radius * np.cos(t), radius * np.sin(t)], 1)
    r = radius * np.sqrt(rng.uniform(0, 1, n // 4))
    t2 = rng.uniform(0, 2 * np.pi, n // 4)
    caps = np.stack([np.where(np.arange(n // 4) % 2 == 0, length / 2, -length / 2), r * np.cos(t2), r * np.sin(t2)], 1)
    return np.vstack([side, caps])


def place(local, Q, t):
    return local @ Q.T + np.asarray(t)


def rot(seed):
    return Rotation.random(random_state=seed).as_matrix()


def abs_cos(a, b):
    return abs(float(np.dot(a, b)) / (np.linalg.norm(a) * np.linalg.norm(b)))


def assert_frame_ok(p):
    for v in (p.longitudinal, p.normal, p.binormal):
        assert abs(np.linalg.norm(v) - 1.0) <= 1e-12, v
    assert abs(p.longitudinal @ p.normal) < 1e-10
    np.testing.assert_allclose(p.binormal, np.cross(p.longitudinal, p.normal), atol=1e-12)
    # (longitudinal, normal, binormal) right-handed
    assert abs(np.linalg.det(np.stack([p.longitudinal, p.normal, p.binormal], 1)) - 1.0) <= 1e-10


def seen_box(size, Q, t, view, rng, n=500, noise=3e-4):
    """Points on the faces of the box (size in its own x, y, z; rotation Q, centre t) that face ``view`` (unit vector
    from the box toward the camera)."""
    half = np.asarray(size, float) / 2
    faces = [(k, sgn) for k in range(3) for sgn in (1.0, -1.0) if sgn * (Q[:, k] @ view) > 0.05]
    weight = np.array([np.prod(np.delete(2 * half, k)) * sgn * (Q[:, k] @ view) for k, sgn in faces])
    out = []
    for (k, sgn), m in zip(faces, rng.multinomial(n, weight / weight.sum()), strict=True):
        local = rng.uniform(-half, half, size=(m, 3))
        local[:, k] = sgn * half[k]
        out.append(local)
    pts = np.vstack(out) @ Q.T + t
    return pts + rng.normal(0.0, noise, size=(len(pts), 1)) * view


def view_from(azimuth_deg, elevation_deg):
    a, e = np.radians(azimuth_deg), np.radians(elevation_deg)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


def yaw(deg):
    return Rotation.from_euler("z", deg, degrees=True).as_matrix()


def angle_deg(a, b):
    """Sign-free angle between two directions."""
    return float(np.degrees(np.arccos(np.clip(abs_cos(a, b), 0.0, 1.0))))


def seen_ellipsoid(radii, Q, t, view, rng, n=600, noise=3e-4):
    u = rng.normal(size=(20 * n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    normal_local = u / np.asarray(radii)  # the outward normal of the ellipsoid at radii * u, in its frame
    seen = (normal_local @ Q.T) @ view > 0
    pts = (u[seen][:n] * np.asarray(radii)) @ Q.T + t
    return pts + rng.normal(0.0, noise, size=(len(pts), 1)) * view


def seen_capsule(length, radius, Q, t, view, rng, n=800):
    pts = cylinder_surface(length, radius, 4 * n, rng)
    pts = pts[np.abs(pts[:, 0]) < length / 2 - 1e-9]  # the side only, then two hemispherical caps
    caps = rng.normal(size=(2 * n, 3))
    caps = radius * caps / np.linalg.norm(caps, axis=1, keepdims=True)
    caps[:, 0] = np.where(caps[:, 0] > 0, caps[:, 0] + length / 2, caps[:, 0] - length / 2)
    local = np.vstack([pts, caps])
    axis = np.clip(local[:, 0], -length / 2, length / 2)
    normal_local = local - np.stack([axis, np.zeros_like(axis), np.zeros_like(axis)], 1)
    keep = (normal_local @ Q.T) @ view > 0
    return rng.permutation(local[keep])[:n] @ Q.T + t



def assert_sign_convention(p):
    """The documented rule, checked on the output alone."""
    l, n = p.longitudinal, p.normal
    k = int(np.argmax(np.abs(l)))
    assert l[k] > 0, f"longitudinal {l} does not point to its largest component's positive side"
    if abs(n[2]) >= np.sqrt(0.5):
        assert n[2] > 0, f"mostly vertical normal {n} does not point up"
    else:
        k = int(np.argmax(np.abs(n)))
        assert n[k] > 0, f"normal {n} does not point to its largest component's positive side"


__all__ = ["abs_cos", "angle_deg", "assert_frame_ok", "assert_sign_convention", "box_surface_random",
           "box_volume_grid", "box_volume_random", "cylinder_surface", "place", "rot", "seen_box", "seen_capsule",
           "seen_ellipsoid", "view_from", "yaw"]
