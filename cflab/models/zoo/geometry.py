"""Rig geometry for the physics estimators: pixels → bending-plane metres, and the catheter.

Two forms, both JSON (``geometry.json``, or read from a cflab data set's ``meta.json``):

**simple** — an undistorted, fronto-parallel view (image x right, y down)::

    {"px_per_m": 4500.0, "base_px": [0.0, 140.0], "base_angle_rad": 0.0,
     "length_m": 0.060, "ei_Nm2": 4.3e-4}

``base_px`` is the pixel of the clamped base, ``base_angle_rad`` the direction of the clamped
tangent in the image, counter-clockwise as seen (toward image up) from image +x. The plane's
``y`` axis (the bending side, the sign of ``fy``) points to image up for ``base_angle_rad = 0``.

**calibrated** — what our rig produces (``cflab.camera.CameraModel`` + plane pose)::

    {"camera": {"fx_px": ..., "fy_px": ..., "cx_px": ..., "cy_px": ..., "dist": [5 values],
                "width_px": 640, "height_px": 480},
     "distance_m": 0.168, "base_px": [8.0, 330.0], "roll_rad": 0.0,
     "length_m": 0.065, "ei_Nm2": 4.3e-4, "stiffening_m": 0.0312, "diameter_m": 2.33e-3}

``base_px`` is the (distorted) pixel of the clamp, ``distance_m`` the plane's depth, the plane
is parallel to the image plane; ``roll_rad`` is the camera's roll about its optical axis (the
angle of the plane's x axis in the undistorted image, counter-clockwise as seen).

Optional in both: ``stiffening_m`` (0), ``diameter_m`` (the rounded tip cap ends one radius
beyond the end of the centreline; 0: the visible tip is the end of the centreline; not given:
the physics estimators measure the radius in each frame, as half the shaft's median width
across the centreline's normal profiles), ``contact`` =
``{"face_angle_deg": 55.0, "mu": 0.1}`` (the face the tip pushes on, as in
``cflab.config.ContactConfig``: the force then lies in that friction cone).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cflab.camera import CameraModel

__all__ = ["RigGeometry", "load_geometry"]

_KEYS = {"px_per_m", "base_px", "base_angle_rad", "camera", "distance_m", "roll_rad",
         "length_m", "ei_Nm2", "stiffening_m", "diameter_m", "contact"}


@dataclass(frozen=True)
class RigGeometry:
    """Where the bending plane is in the image, and the catheter's mechanics.

    See the module docstring for the two JSON forms. ``camera is None`` is the simple form.
    """

    length_m: float
    ei_Nm2: float
    base_px: tuple[float, float]
    stiffening_m: float = 0.0
    diameter_m: float | None = None
    px_per_m: float | None = None
    base_angle_rad: float = 0.0
    camera: CameraModel | None = None
    distance_m: float | None = None
    roll_rad: float = 0.0
    face_angle_deg: float | None = None
    mu: float | None = None

    def __post_init__(self) -> None:
        for name in ("length_m", "ei_Nm2"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"geometry.{name} must be > 0, got {v!r}")
        for name in ("stiffening_m", "diameter_m"):
            v = getattr(self, name)
            if v is None and name == "diameter_m":
                continue
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"geometry.{name} must be >= 0, got {v!r}")
        b = tuple(float(c) for c in self.base_px)
        if len(b) != 2 or not all(map(math.isfinite, b)):
            raise ValueError(f"geometry.base_px must be (x, y) px, got {self.base_px!r}")
        object.__setattr__(self, "base_px", b)
        if self.camera is None:
            if self.px_per_m is None or not self.px_per_m > 0:
                raise ValueError("geometry: give either px_per_m (simple form) or camera + "
                                 f"distance_m (calibrated form), got px_per_m={self.px_per_m!r}")
        elif self.distance_m is None or not self.distance_m > 0:
            raise ValueError(f"geometry.distance_m must be > 0, got {self.distance_m!r}")
        if self.camera is not None:
            object.__setattr__(self, "_base_n",
                               self.camera.pixels_to_normalized(np.array([b]))[0].copy())

    # ------------------------------------------------------------------ mapping
    @property
    def has_contact(self) -> bool:
        return self.face_angle_deg is not None and self.mu is not None

    @property
    def tip_cap_m(self) -> float | None:
        """Distance from the end of the centreline to the visible tip, m (None: not given, to
        be measured in the image)."""
        return None if self.diameter_m is None else 0.5 * self.diameter_m

    def to_plane(self, uv_px) -> np.ndarray:
        """(n, 2) pixels (x right, y down) → (n, 2) bending-plane metres (x along the clamped
        tangent from the clamp, y toward the bending side)."""
        uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
        # one-entry memo: several parts of one estimate (the physics fit, the shape features)
        # map the same centreline; the copy keeps a caller's later edit out of the memo
        memo = self.__dict__.get("_plane_memo")
        if memo is not None and memo[0].shape == uv.shape and np.array_equal(memo[0], uv):
            return memo[1].copy()
        out = self._to_plane(uv)
        object.__setattr__(self, "_plane_memo", (uv.copy(), out.copy()))
        return out

    def _to_plane(self, uv) -> np.ndarray:
        if self.camera is None:
            d = np.stack([uv[:, 0] - self.base_px[0], self.base_px[1] - uv[:, 1]], axis=1)
            d /= self.px_per_m
            ang = self.base_angle_rad
        else:
            xn = _bilinear(self._normalized_grid(), uv)
            d = self.distance_m * np.stack([xn[:, 0] - self._base_n[0],
                                            self._base_n[1] - xn[:, 1]], axis=1)
            ang = self.roll_rad
        c, s = math.cos(ang), math.sin(ang)
        return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)

    def _normalized_grid(self) -> np.ndarray:
        """Undistorted normalized coordinates of every pixel (H, W, 2), computed once (the
        distortion is smooth: bilinear interpolation between pixels is exact to ~1e-6 px)."""
        grid = self.__dict__.get("_grid")
        if grid is None:
            cam = self.camera
            u, v = np.meshgrid(np.arange(cam.width_px, dtype=float),
                               np.arange(cam.height_px, dtype=float))
            grid = cam.pixels_to_normalized(np.stack([u.ravel(), v.ravel()], axis=1))
            grid = grid.reshape(cam.height_px, cam.width_px, 2)
            object.__setattr__(self, "_grid", grid)
        return grid

    def metres_per_px(self) -> float:
        """Approximate scale at the clamp, m/px."""
        if self.camera is None:
            return 1.0 / self.px_per_m
        return self.distance_m / self.camera.fx_px

    def replace(self, **changes) -> RigGeometry:
        return dataclasses.replace(self, **changes)

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict:
        d = {"length_m": self.length_m, "ei_Nm2": self.ei_Nm2, "base_px": list(self.base_px),
             "stiffening_m": self.stiffening_m}
        if self.diameter_m is not None:
            d["diameter_m"] = self.diameter_m
        if self.camera is None:
            d.update(px_per_m=self.px_per_m, base_angle_rad=self.base_angle_rad)
        else:
            cam = {f.name: getattr(self.camera, f.name) for f in dataclasses.fields(self.camera)}
            cam["dist"] = list(cam["dist"])
            d.update(camera=cam, distance_m=self.distance_m, roll_rad=self.roll_rad)
        if self.has_contact:
            d["contact"] = {"face_angle_deg": self.face_angle_deg, "mu": self.mu}
        return d

    @classmethod
    def from_dict(cls, data: dict) -> RigGeometry:
        unknown = sorted(set(data) - _KEYS)
        if unknown:
            raise ValueError(f"geometry: unknown field(s) {unknown}; expected some of "
                             f"{sorted(_KEYS)}")
        kw = {k: v for k, v in data.items() if k not in ("camera", "contact")}
        if "camera" in data:
            cam = dict(data["camera"])
            cam["dist"] = tuple(cam.get("dist", (0.0,) * 5))
            kw["camera"] = CameraModel(**cam)
        if "contact" in data and data["contact"]:
            kw["face_angle_deg"] = float(data["contact"]["face_angle_deg"])
            kw["mu"] = float(data["contact"]["mu"])
        try:
            return cls(**kw)
        except TypeError as exc:
            raise ValueError(f"geometry: {exc}") from None

    @classmethod
    def from_rig_dict(cls, rig: dict) -> RigGeometry:
        """From a :class:`cflab.config.RigConfig` as a dict (a data set's ``meta.json``)."""
        from cflab.config import RigConfig
        from cflab.config.io import config_from_dict

        cfg = config_from_dict(RigConfig, rig)
        cat, cam, con = cfg.catheter, cfg.camera, cfg.contact
        return cls(length_m=cat.length_m, ei_Nm2=cat.ei_Nm2, stiffening_m=cat.stiffening_m,
                   diameter_m=cat.diameter_m, base_px=tuple(cam.base_px), camera=cam.intrinsics,
                   distance_m=cam.distance_m, face_angle_deg=con.face_angle_deg, mu=con.mu)

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")
        return path


def _bilinear(grid: np.ndarray, uv: np.ndarray) -> np.ndarray:
    h, w = grid.shape[:2]
    x = np.clip(uv[:, 0], 0.0, w - 1.000001)
    y = np.clip(uv[:, 1], 0.0, h - 1.000001)
    x0 = x.astype(np.int64)
    y0 = y.astype(np.int64)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    g00, g01 = grid[y0, x0], grid[y0, x0 + 1]
    g10, g11 = grid[y0 + 1, x0], grid[y0 + 1, x0 + 1]
    out = (g00 * (1 - fx) + g01 * fx) * (1 - fy) + (g10 * (1 - fx) + g11 * fx) * fy
    return out


def load_geometry(source) -> RigGeometry:
    """A :class:`RigGeometry` from a ``geometry.json`` file, a data-set folder (its
    ``geometry.json`` if present, else the rig in its ``meta.json``), or a dict.

    Raises
    ------
    ValueError
        When the folder holds neither, or a field is wrong (named).
    """
    if isinstance(source, RigGeometry):
        return source
    if isinstance(source, dict):
        return RigGeometry.from_dict(source)
    p = Path(source)
    if p.is_dir():
        if (p / "geometry.json").is_file():
            return load_geometry(p / "geometry.json")
        meta = p / "meta.json"
        if meta.is_file():
            m = json.loads(meta.read_text())
            rig = (m.get("identity") or {}).get("rig") or m.get("rig")
            if rig:
                return RigGeometry.from_rig_dict(rig)
            if m.get("geometry"):
                return RigGeometry.from_dict(m["geometry"])
        raise ValueError(f"{p}: no geometry.json and no rig in meta.json; give --geometry FILE")
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such geometry file")
    try:
        data = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p}: not JSON ({exc})") from None
    try:
        return RigGeometry.from_dict(data)
    except ValueError as exc:
        raise ValueError(f"{p}: {exc}") from None
