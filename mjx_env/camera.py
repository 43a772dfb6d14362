"""Pinhole camera with Brown-Conrady distortion: intrinsics, projection, deprojection (paper
eq. (8): Deproj(i, j, d) = (d * U((i, j) - P) / F), d)), and camera <-> world transforms.

Camera frame: OpenCV's (x right, y down, z forward); depth is the z coordinate (as a RealSense
reports it). World frame: z up. Pure functions on arrays; vmap them over pixels or envs.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp

# RealSense D435i colour stream at 1280x720 (about 69 x 42 degrees field of view)
D435I_1280x720 = dict(fx=920.0, fy=920.0, cx=640.0, cy=360.0)


@dataclass(frozen=True)
class Intrinsics:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    dist: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)  # k1 k2 p1 p2 k3

    @property
    def has_distortion(self) -> bool:
        return any(self.dist)


def d435i(width: int = 100, height: int = 100, dist=(0.0,) * 5) -> Intrinsics:
    """D435i-like intrinsics scaled from 1280x720 to ``width`` x ``height`` pixels."""
    sx, sy = width / 1280.0, height / 720.0
    d = D435I_1280x720
    return Intrinsics(
        d["fx"] * sx, d["fy"] * sy, d["cx"] * sx, d["cy"] * sy, width, height, tuple(dist)
    )


def _distort(intr: Intrinsics, x, y):
    k1, k2, p1, p2, k3 = intr.dist
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return xd, yd


def _undistort(intr: Intrinsics, xd, yd, iters: int = 20):
    """U_Model: invert the distortion by fixed-point iteration (as cv2.undistortPoints)."""
    k1, k2, p1, p2, k3 = intr.dist
    x, y = xd, yd
    for _ in range(iters):
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x, y = (xd - dx) / radial, (yd - dy) / radial
    return x, y


def project(intr: Intrinsics, p_cam):
    """p_cam [..., 3] camera frame -> (uv [..., 2] pixels (u = column, v = row), depth [...])."""
    z = p_cam[..., 2]
    x, y = p_cam[..., 0] / z, p_cam[..., 1] / z
    if intr.has_distortion:
        x, y = _distort(intr, x, y)
    return jnp.stack([intr.fx * x + intr.cx, intr.fy * y + intr.cy], -1), z


def deproject(intr: Intrinsics, uv, depth):
    """eq. (8): pixels uv [..., 2] with depth [...] -> camera-frame points [..., 3]."""
    x = (uv[..., 0] - intr.cx) / intr.fx
    y = (uv[..., 1] - intr.cy) / intr.fy
    if intr.has_distortion:
        x, y = _undistort(intr, x, y)
    return jnp.stack([x * depth, y * depth, depth], -1)


def rot_z(yaw):
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    z, o = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack([jnp.stack([c, -s, z]), jnp.stack([s, c, z]), jnp.stack([z, z, o])])


def camera_pose(base_pos, base_yaw, mount=(0.28, 0.0, 0.05), pitch_down_deg: float = 10.0):
    """World pose (R [3, 3] camera-to-world, t [3]) of a camera mounted at ``mount`` (body frame:
    x forward, y left, z up) on a base at ``base_pos`` [3] with heading ``base_yaw``, tilted down
    by ``pitch_down_deg``."""
    a = jnp.deg2rad(pitch_down_deg)
    # camera axes in the body frame: z = forward tilted down, x = right, y = z cross x (down-ish)
    fwd = jnp.array([jnp.cos(a), 0.0, -jnp.sin(a)])
    right = jnp.array([0.0, -1.0, 0.0])
    down = jnp.cross(fwd, right)
    r_body = jnp.stack([right, down, fwd], axis=1)  # columns: camera x, y, z in body coordinates
    r_yaw = rot_z(base_yaw)
    return r_yaw @ r_body, jnp.asarray(base_pos) + r_yaw @ jnp.asarray(mount, jnp.float32)


def cam_to_world(pose, p_cam):
    r, t = pose
    return p_cam @ r.T + t


def world_to_cam(pose, p_world):
    r, t = pose
    return (p_world - t) @ r
