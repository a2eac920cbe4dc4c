"""Orbit camera and the projection matrices (numpy, column-vector convention: clip = P @ V @ x).

Polar axis +Z: the plane lies in z = 0 facing +Z; a baked asset is viewed along -Z at polar 0.
Azimuth 0 tilts the camera towards -Y (the bottom edge of a texture), so at polar 0 the image shows
the texture upright (image up = +v) and at grazing angles the texture's bottom edge is nearest.
Matrices go to GL as ``m.T`` bytes (GL is column-major).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


def spherical_direction(polar_deg: float, azimuth_deg: float) -> np.ndarray:
    """Unit vector at ``polar_deg`` from +Z; azimuth 0 = towards -Y, 90 = towards +X.

    Returns
    -------
    (3,) float64
    """
    t, p = math.radians(polar_deg), math.radians(azimuth_deg)
    return np.array([math.sin(t) * math.sin(p), -math.sin(t) * math.cos(p), math.cos(t)])


def look_at(
    eye: Sequence[float] | np.ndarray, target: Sequence[float] | np.ndarray, up: Sequence[float] | np.ndarray
) -> np.ndarray:
    """World -> view matrix (right-handed, the camera looks down its -Z).

    Returns
    -------
    (4, 4) float64
    """
    eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
    forward = target - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = right, true_up, -forward
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def perspective(fov_y_deg: float, aspect: float, near: float, far: float) -> np.ndarray:
    """OpenGL perspective projection (clip z in [-w, w]).

    Returns
    -------
    (4, 4) float64
    """
    f = 1.0 / math.tan(math.radians(fov_y_deg) / 2.0)
    m = np.zeros((4, 4))
    m[0, 0] = f / aspect
    m[1, 1] = f
    m[2, 2] = (far + near) / (near - far)
    m[2, 3] = 2.0 * far * near / (near - far)
    m[3, 2] = -1.0
    return m


@dataclass(frozen=True)
class OrbitCamera:
    """A camera on a sphere around ``target``, looking at it.

    Attributes
    ----------
    target : (3,) tuple of float
        World point looked at.
    distance : float
        Eye distance from the target, world units.
    polar_deg : float
        Angle between the view direction and +Z (the plane's normal), degrees.
    azimuth_deg : float
        Rotation about +Z; 0 = the camera sits towards -Y.
    fov_deg : float
        Vertical field of view, degrees.
    """

    target: tuple = (0.0, 0.0, 0.0)
    distance: float = 2.0
    polar_deg: float = 0.0
    azimuth_deg: float = 0.0
    fov_deg: float = 35.0

    @property
    def eye(self) -> np.ndarray:
        """(3,) float64 eye position, world."""
        return np.asarray(self.target, dtype=np.float64) + self.distance * spherical_direction(
            self.polar_deg, self.azimuth_deg
        )

    @property
    def up(self) -> np.ndarray:
        """(3,) float64 unit up vector: perpendicular to the view; +Y at polar 0 and azimuth 0."""
        return spherical_direction(self.polar_deg - 90.0, self.azimuth_deg)

    def view(self) -> np.ndarray:
        return look_at(self.eye, self.target, self.up)

    def projection(self, aspect: float) -> np.ndarray:
        return perspective(self.fov_deg, aspect, self.distance * 0.02, self.distance * 10.0)

    def view_projection(self, aspect: float) -> np.ndarray:
        """(4, 4) float64 world -> clip."""
        return self.projection(aspect) @ self.view()

    def project(self, points: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """World points -> pixel coordinates (x right, y down, row 0 = top), for tests and overlays.

        Parameters
        ----------
        points : (n, 3) float
        size : (int, int)
            Image width, height.

        Returns
        -------
        (n, 2) float64
        """
        w, h = size
        p = np.c_[np.asarray(points, dtype=np.float64), np.ones(len(points))] @ self.view_projection(w / h).T
        ndc = p[:, :2] / p[:, 3:4]
        return np.c_[(ndc[:, 0] + 1.0) * 0.5 * w, (1.0 - ndc[:, 1]) * 0.5 * h]
