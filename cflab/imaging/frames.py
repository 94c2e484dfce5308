"""Rigid poses and the frames of the adaptive-imaging set-up (thesis §4.2.4).

Frames (all right-handed, metres and radians):

``W`` — rig/world frame
    Origin at the EM sensor at the junction of the distal (deflectable) and the stiff shaft
    with the handle at roll 0; ``x`` along the shaft toward the tip, ``y`` the bending
    direction of the data set (image *up* in the data-set view), ``z = x × y`` (toward the
    data-set camera).
``J`` — junction / bending-plane frame
    Rigidly attached to the shaft at the junction: ``x`` along the shaft, ``y`` in the bending
    plane, ``z`` its normal. The bending-plane coordinates ``(X, Y)`` of
    :mod:`cflab.sim.render` are ``J``'s ``(x, y)``. Handle roll ``φ`` turns ``J`` about ``x``:
    ``R_WJ = R_x(φ)``.
``C`` — camera frame (OpenCV)
    ``x`` right, ``y`` down, ``z`` along the optical axis.

A :class:`Pose` ``T_AB`` maps ``B`` coordinates to ``A`` coordinates:
``p_A = T_AB.rotation @ p_B + T_AB.position_m``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cflab.camera import CameraModel, PlanePose, rot_x, rot_y

__all__ = ["Pose", "rot_x", "rot_y", "rot_z", "rotation_vector", "from_rotation_vector",
           "rotation_angle_rad", "decompose_plane_rotation"]


def rot_z(angle_rad: float) -> np.ndarray:
    """Rotation matrix about ``z`` by ``angle_rad`` (rad)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_vector(rotation: np.ndarray) -> np.ndarray:
    """Axis-angle vector (rad) of a rotation matrix (inverse of :func:`from_rotation_vector`)."""
    r = np.asarray(rotation, float)
    cos_a = min(1.0, max(-1.0, (np.trace(r) - 1.0) / 2.0))
    angle = math.acos(cos_a)
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if angle < 1e-9:
        return 0.5 * w
    if math.pi - angle < 1e-6:  # near 180 deg: axis from the symmetric part
        m = (r + np.eye(3)) / 2.0
        axis = m[int(np.argmax(np.diag(m)))]
        axis = axis / np.linalg.norm(axis)
        return angle * axis
    return angle / (2.0 * math.sin(angle)) * w


def from_rotation_vector(rotvec) -> np.ndarray:
    """Rotation matrix of an axis-angle vector (rad), Rodrigues' formula."""
    v = np.asarray(rotvec, float).reshape(3)
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
        return np.eye(3) + k
    k = v / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def rotation_angle_rad(rotation: np.ndarray) -> float:
    """Angle (rad, in [0, π]) of a rotation matrix."""
    return float(np.linalg.norm(rotation_vector(rotation)))


def _orthonormalise(r: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(r)
    out = u @ vt
    if np.linalg.det(out) < 0:
        u[:, -1] *= -1
        out = u @ vt
    return out


@dataclass(frozen=True, eq=False)
class Pose:
    """Rigid transform ``T_AB``: ``p_A = rotation @ p_B + position_m``.

    Parameters
    ----------
    rotation : (3, 3) array_like
        Proper rotation (re-orthonormalised if within 1e-6 of one).
    position_m : (3,) array_like
        Origin of ``B`` in ``A``, metres.
    """

    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    position_m: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        r = np.array(self.rotation, dtype=float)
        p = np.array(self.position_m, dtype=float).reshape(-1)
        if r.shape != (3, 3) or not np.all(np.isfinite(r)):
            raise ValueError(f"rotation must be a finite 3x3 matrix, got shape {r.shape}")
        if not np.allclose(r.T @ r, np.eye(3), atol=1e-6) or np.linalg.det(r) <= 0:
            raise ValueError("rotation must be a proper rotation matrix")
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"position_m must be 3 finite numbers, got {self.position_m!r}")
        r = _orthonormalise(r)
        r.setflags(write=False)
        p.setflags(write=False)
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "position_m", p)

    def __matmul__(self, other: "Pose") -> "Pose":
        """Composition ``T_AC = T_AB @ T_BC``."""
        return Pose(self.rotation @ other.rotation,
                    self.rotation @ other.position_m + self.position_m)

    def inverse(self) -> "Pose":
        """``T_BA``."""
        rt = self.rotation.T
        return Pose(rt, -rt @ self.position_m)

    def apply(self, points_m: np.ndarray) -> np.ndarray:
        """Map ``(n, 3)`` points (m) from ``B`` to ``A``."""
        p = np.atleast_2d(np.asarray(points_m, float))
        return p @ self.rotation.T + self.position_m

    def distance_to(self, other: "Pose") -> tuple[float, float]:
        """``(translation distance m, rotation angle rad)`` between two poses."""
        return (float(np.linalg.norm(self.position_m - other.position_m)),
                rotation_angle_rad(self.rotation.T @ other.rotation))

    def to_dict(self) -> dict:
        """JSON-friendly ``{"rotation": 3x3 list, "position_m": 3 list}``."""
        return {"rotation": self.rotation.tolist(), "position_m": self.position_m.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "Pose":
        return cls(d["rotation"], d["position_m"])

    def as_plane_pose(self) -> PlanePose:
        """This pose, read as ``T_CJ`` (bending plane in the camera frame), as a
        :class:`cflab.camera.PlanePose`."""
        return PlanePose(rotation=self.rotation, origin_m=self.position_m)

    @classmethod
    def from_plane_pose(cls, plane: PlanePose) -> "Pose":
        """``T_CJ`` from a :class:`PlanePose`."""
        return cls(plane.rotation, plane.origin_m)


#: Rotation of a plane that faces the camera (plane x = image +u, plane y = image −v).
FACING = np.diag([1.0, -1.0, -1.0])


def decompose_plane_rotation(rotation: np.ndarray) -> tuple[float, float, float]:
    """Write a plane rotation in the camera frame as ``FACING @ R_x(a) @ R_y(b) @ R_z(c)``.

    ``a, b`` are the renderer's ``plane_tilt_deg`` (converted to radians); ``c`` is an in-plane
    rotation about the plane normal. Returns ``(a_rad, b_rad, c_rad)``.
    """
    m = FACING.T @ np.asarray(rotation, float)  # = Rx(a) Ry(b) Rz(c)
    b = math.asin(max(-1.0, min(1.0, m[0, 2])))
    a = math.atan2(-m[1, 2], m[2, 2])
    c = math.atan2(-m[0, 1], m[0, 0])
    return a, b, c


def reference_plane_pose(camera: CameraModel, distance_m: float, base_px) -> Pose:
    """``T_CJ`` of the data set's view: the plane faces the camera at depth ``distance_m`` (m)
    and the junction (plane origin) appears at the distorted pixel ``base_px`` (px)."""
    ideal = camera.pixels_to_normalized(np.asarray(base_px, float))[0]
    return Pose(FACING, distance_m * np.array([ideal[0], ideal[1], 1.0]))


__all__ += ["FACING", "reference_plane_pose"]
