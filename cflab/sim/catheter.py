"""Planar large-deflection mechanics of the catheter's distal shaft.

The shaft is modelled as a planar, inextensible, unshearable Euler elastica (Kirchhoff rod)
of length ``L`` clamped at the origin with its tangent along +x.  The bending moment is

.. math:: M(\\kappa) = EI\\,\\kappa\\,(1 + a\\,|\\kappa|),

with ``a = stiffening_m`` (0 gives the linear elastica).  For a dead tip force
:math:`F = (f_x, f_y)` the tangent angle :math:`\\theta(s)` obeys
:math:`(M(\\theta'))' = f_x \\sin\\theta - f_y \\cos\\theta`, :math:`\\theta(0) = 0`,
:math:`\\theta'(L) = 0`.

Discretisation
--------------
The rod is split into ``N`` equal segments of length ``h = L/N`` with one angle
:math:`\\theta_i` per segment (located at the segment midpoint).  The clamp is the ghost angle
:math:`\\theta_0 = 0` half a segment before the first midpoint, so that the discrete energy

.. math:: U = \\sum_j \\ell_j W(\\Delta\\theta_j/\\ell_j) - F\\cdot r_{tip},
          \\qquad r_{tip} = h\\sum_i (\\cos\\theta_i, \\sin\\theta_i),

(``l_0 = h/2``, ``l_j = h`` otherwise, :math:`W' = M`) is a second-order accurate model whose
Hessian is tridiagonal (the load term only adds to the diagonal).  The nodes of the discrete
rod are exactly ``h`` apart (inextensible).

Two entry points are provided:

* :func:`cantilever_shape` -- the exact-elastica centreline for a dead tip load, computed by
  load continuation from zero (so compressive loads follow the branch continuous from the
  unloaded rod), Newton minimisation with line search, and Richardson extrapolation
  (``N`` and ``2N``) for fourth-order accuracy.
* :class:`RodContactSolver` -- a fast quasi-static frictional (Coulomb) unilateral contact of
  the tip against a straight rigid face moved by a stage, using a return mapping
  (free / stick / slip) and Newton on the bordered KKT systems, warm-started from the previous
  step.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg.lapack import dgtsv as _dgtsv
from scipy.linalg.lapack import dpttrf as _dpttrf
from scipy.linalg.lapack import dpttrs as _dpttrs

from cflab._validation import NONNEG, POSITIVE, as_real

__all__ = [
    "ContactFace",
    "ContactResult",
    "ContactState",
    "RodContactSolver",
    "cantilever_shape",
]

_logger = logging.getLogger(__name__)

_MODES = ("free", "stick", "slip")
#: Minimum number of internal segments used by :func:`cantilever_shape` (coarse level).
_MIN_SEGMENTS_SHAPE = 256
#: Default minimum number of segments of :class:`RodContactSolver`.
_MIN_SEGMENTS_CONTACT = 100
#: Largest dimensionless load increment F L^2 / EI per continuation step.
_RAMP_STEP = 0.25


# --------------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------------
def _vec2(name: str, value) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite 2-vector, got {value!r}") from None
    if v.shape != (2,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be a finite 2-vector, got {value!r}")
    return v


def _unit2(name: str, value) -> np.ndarray:
    v = _vec2(name, value)
    norm = math.hypot(v[0], v[1])
    if norm == 0.0:
        raise ValueError(f"{name} must be a non-zero 2-vector, got {value!r}")
    return v / norm


def _n_points(value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 2:
        raise ValueError(f"n_points must be an integer >= 2, got {value!r}")
    return int(value)


# --------------------------------------------------------------------------------------------
# discrete elastica
# --------------------------------------------------------------------------------------------
class _Rod:
    """Discrete planar elastica with ``n`` segment angles (see module docstring)."""

    def __init__(self, length_m: float, ei_Nm2: float, n_segments: int, stiffening_m: float,
                 kappa0_per_m: float = 0.0):
        self.kappa0 = float(kappa0_per_m)  # natural curvature (1/m): moment M(κ − κ0)
        self.length_m = length_m
        self.ei = ei_Nm2
        self.a = stiffening_m
        self.n = int(n_segments)
        self.h = length_m / self.n
        ell = np.full(self.n, self.h)
        ell[0] = 0.5 * self.h  # clamp half a segment before the first midpoint
        self.ell = ell
        self.inv_ell = 1.0 / ell
        self.linear = stiffening_m == 0.0
        k = ei_Nm2 * self.inv_ell  # linear link stiffness
        self.k_lin = k
        self.diag_lin = k + np.append(k[1:], 0.0)
        self.off_lin = -k[1:]

    # bending part ---------------------------------------------------------------------------
    def bending(self, theta: np.ndarray):
        """Bending gradient ``dE/dtheta`` (N m), Hessian diagonal and off-diagonal (N m)."""
        d = np.diff(theta, prepend=0.0)
        kappa = d * self.inv_ell - self.kappa0
        if self.linear:
            m = self.ei * kappa
            diag = self.diag_lin.copy()
            off = self.off_lin
        else:
            ak = self.a * np.abs(kappa)
            m = self.ei * kappa * (1.0 + ak)
            k = self.ei * (1.0 + 2.0 * ak) * self.inv_ell
            diag = k + np.append(k[1:], 0.0)
            off = -k[1:]
        grad = m - np.append(m[1:], 0.0)
        return grad, diag, off

    def bending_energy(self, theta: np.ndarray) -> float:
        kappa = np.diff(theta, prepend=0.0) * self.inv_ell - self.kappa0
        w = 0.5 * kappa * kappa
        if not self.linear:
            w = w + self.a * np.abs(kappa) ** 3 / 3.0
        return float(self.ei * np.dot(self.ell, w))

    def natural_theta(self) -> np.ndarray:
        """Segment angles of the unloaded shape (a circular arc ``θ = κ0 s``), rad."""
        return self.kappa0 * (np.arange(self.n) + 0.5) * self.h

    def nodes(self, theta: np.ndarray) -> np.ndarray:
        """Node positions (N+1, 2) in metres, base first."""
        pts = np.zeros((self.n + 1, 2))
        np.cumsum(self.h * np.cos(theta), out=pts[1:, 0])
        np.cumsum(self.h * np.sin(theta), out=pts[1:, 1])
        return pts

    def tip(self, theta: np.ndarray) -> np.ndarray:
        return self.h * np.array([np.cos(theta).sum(), np.sin(theta).sum()])


def _tri_solve(diag: np.ndarray, off: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve a symmetric tridiagonal system (general LU with partial pivoting)."""
    _, _, _, x, info = _dgtsv(off.copy(), diag, off.copy(), rhs,
                              overwrite_dl=1, overwrite_d=1, overwrite_du=1, overwrite_b=1)
    if info != 0:
        raise np.linalg.LinAlgError("singular tridiagonal system")
    return x


# --------------------------------------------------------------------------------------------
# free cantilever under a dead tip load
# --------------------------------------------------------------------------------------------
def _minimise(rod: _Rod, force: np.ndarray, theta: np.ndarray, max_iter: int = 60):
    """Newton minimisation of the discrete energy with Armijo line search.

    Returns the converged angles or ``None`` on failure.
    """
    fx, fy = float(force[0]), float(force[1])
    h = rod.h

    def energy(th):
        return rod.bending_energy(th) - h * (fx * np.cos(th).sum() + fy * np.sin(th).sum())

    theta = theta.copy()
    u = energy(theta)
    for _ in range(max_iter):
        c, s = np.cos(theta), np.sin(theta)
        grad, diag, off = rod.bending(theta)
        grad = grad + h * (fx * s - fy * c)
        diag = diag + h * (fx * c + fy * s)
        # modified Cholesky: shift until positive definite (deterministic doubling)
        shift = 0.0
        scale = float(np.max(np.abs(diag)))
        for _k in range(60):
            dd, ee, info = _dpttrf(diag + shift, off)
            if info == 0:
                break
            shift = max(2.0 * shift, 1e-8 * scale)
        else:  # pragma: no cover - cannot happen for finite input
            return None
        step, info = _dpttrs(dd, ee, -grad[:, None])
        step = step[:, 0]
        smax = float(np.max(np.abs(step)))
        if not math.isfinite(smax):
            return None
        if smax > 0.5:  # trust-region-like cap on the angle update (rad)
            step *= 0.5 / smax
            smax = 0.5
        if smax < 1e-7 and shift == 0.0:
            theta = theta + step  # quadratic regime: take the full step
            if smax < 1e-12:
                return theta
            u = energy(theta)
            continue
        slope = float(np.dot(grad, step))
        alpha = 1.0
        for _ls in range(40):
            trial = theta + alpha * step
            ut = energy(trial)
            if ut <= u + 1e-4 * alpha * slope:
                break
            alpha *= 0.5
        else:
            return None
        theta, u = trial, ut
    return None


def _continuation(rod: _Rod, force: np.ndarray, alpha_load: float,
                  theta_start: np.ndarray | None = None) -> np.ndarray:
    """Ramp the load from zero to ``force`` with secant predictor; returns converged angles."""
    n_ramp = max(1, int(math.ceil(alpha_load / _RAMP_STEP)))
    theta_prev = np.zeros(rod.n)
    theta = np.zeros(rod.n) if theta_start is None else theta_start
    for k in range(1, n_ramp + 1):
        guess = 2.0 * theta - theta_prev if k > 1 else theta
        sol = _minimise(rod, force * (k / n_ramp), guess)
        if sol is None:
            sol = _minimise(rod, force * (k / n_ramp), theta)
        if sol is None:
            raise RuntimeError(
                f"cantilever_shape: Newton failed at load step {k}/{n_ramp} for "
                f"tip_force_N={force.tolist()}")
        theta_prev, theta = theta, sol
    return theta


def _equilateral_through(points: np.ndarray, seg_m: float) -> np.ndarray:
    """Equilateral polyline (segment ``seg_m``) from ``points[0]`` ending at ``points[-1]``.

    Segment angles are the chord angles of ``points`` plus the minimum-norm correction that
    makes the end point coincide with ``points[-1]`` (Gauss-Newton, 2 constraints).
    """
    chords = np.diff(points, axis=0)
    phi = np.arctan2(chords[:, 1], chords[:, 0])
    target = points[-1] - points[0]
    scale = max(float(np.hypot(*target)), seg_m)
    for _ in range(8):
        c, s = np.cos(phi), np.sin(phi)
        res = target - seg_m * np.array([c.sum(), s.sum()])
        if float(np.hypot(*res)) < 1e-15 * scale:
            break
        jac = seg_m * np.vstack((-s, c))  # d(end)/d(phi), 2 x M
        gram = jac @ jac.T
        gram += (1e-13 * np.trace(gram) + 1e-300) * np.eye(2)
        phi = phi + jac.T @ np.linalg.solve(gram, res)
    out = np.zeros((phi.size + 1, 2))
    out[0] = points[0]
    out[1:, 0] = points[0, 0] + np.cumsum(seg_m * np.cos(phi))
    out[1:, 1] = points[0, 1] + np.cumsum(seg_m * np.sin(phi))
    return out


def cantilever_shape(length_m, ei_Nm2, tip_force_N, n_points=101, *, stiffening_m=0.0
                     ) -> np.ndarray:
    """Centreline of a clamped elastica under a dead tip force.

    Parameters
    ----------
    length_m : float
        Rod length ``L`` (m), > 0.
    ei_Nm2 : float
        Bending stiffness ``EI`` (N m^2), > 0.
    tip_force_N : array_like, shape (2,)
        Dead force ``(fx, fy)`` (N) applied at the tip; ``fy > 0`` bends toward +y.
    n_points : int, optional
        Number of returned points (>= 2), uniformly spaced in arc length.
    stiffening_m : float, optional
        Curvature-stiffening length ``a`` (m), ``M = EI k (1 + a |k|)``; 0 (default) gives the
        linear elastica.

    Returns
    -------
    numpy.ndarray, shape (n_points, 2)
        Centreline points (m) from the base ``(0, 0)`` to the tip.  Consecutive points are
        exactly ``L / (n_points - 1)`` apart (equilateral polyline, to round-off), the last point
        is the elastica tip.

    Raises
    ------
    ValueError
        On a non-positive / non-finite ``length_m`` or ``ei_Nm2``, a non-finite or wrongly
        shaped ``tip_force_N``, ``n_points < 2`` or a negative ``stiffening_m``.
    RuntimeError
        If Newton fails to converge (not observed for F L^2/EI <= 100).

    Notes
    -----
    The load is ramped from zero in increments of ``F L^2/EI <= 0.25`` (secant predictor,
    Newton with line search), so for compressive loads with several equilibria the branch
    continuous from the unloaded rod is returned.  The discrete solution with ``N`` and ``2N``
    segments (``N >= 256``, a multiple of ``n_points - 1``) is Richardson-extrapolated at the
    output arc lengths, giving tip errors below ~1e-8 L for F L^2/EI <= 10.  Since a chord is
    shorter than the arc it subtends, the equilateral output polyline deviates from the exact
    curve between the tip and the base by at most ``~ k^2 ds^2 L / 24`` (``ds`` the output
    spacing; ~4e-5 L for F L^2/EI = 10 and 101 points).  Deterministic.
    """
    length_m = as_real("length_m", length_m, POSITIVE)
    ei_Nm2 = as_real("ei_Nm2", ei_Nm2, POSITIVE)
    force = _vec2("tip_force_N", tip_force_N)
    n_points = _n_points(n_points)
    stiffening_m = as_real("stiffening_m", stiffening_m, NONNEG)

    m_out = n_points - 1
    seg = length_m / m_out
    alpha_load = float(np.hypot(*force)) * length_m ** 2 / ei_Nm2
    if alpha_load == 0.0:
        pts = np.zeros((n_points, 2))
        pts[:, 0] = np.arange(n_points) * seg
        return pts

    mult = max(1, int(math.ceil(_MIN_SEGMENTS_SHAPE / m_out)))
    n1 = m_out * mult
    rod1 = _Rod(length_m, ei_Nm2, n1, stiffening_m)
    th1 = _continuation(rod1, force, alpha_load)

    rod2 = _Rod(length_m, ei_Nm2, 2 * n1, stiffening_m)
    s1 = (np.arange(n1) + 0.5) * rod1.h
    s2 = (np.arange(2 * n1) + 0.5) * rod2.h
    guess = np.interp(s2, np.concatenate(([0.0], s1, [length_m])),
                      np.concatenate(([0.0], th1, [th1[-1]])))
    th2 = _minimise(rod2, force, guess)
    p1 = rod1.nodes(th1)[::mult]
    if th2 is not None:
        p2 = rod2.nodes(th2)[:: 2 * mult]
    if th2 is None or np.max(np.abs(p2[-1] - p1[-1])) > 1e-2 * length_m:
        _logger.debug("cantilever_shape: fine level restarted by continuation")
        th2 = _continuation(rod2, force, alpha_load)
        p2 = rod2.nodes(th2)[:: 2 * mult]
    pts = (4.0 * p2 - p1) / 3.0
    pts[0] = 0.0
    return _equilateral_through(pts, seg)


# --------------------------------------------------------------------------------------------
# frictional contact with a moving rigid face
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ContactFace:
    """A straight rigid face (a line in the bending plane) translated by a stage.

    Parameters
    ----------
    normal : tuple of float
        Face normal (unit-normalised internally), pointing from the face toward the rod side;
        the face pushes the tip along ``+normal``.
    origin_m : tuple of float
        A point (m) on the face at stage position 0.
    direction : tuple of float
        Stage travel direction (unit-normalised internally); ``direction . normal > 0``.
    mu : float, optional
        Coulomb friction coefficient (-), >= 0.

    Raises
    ------
    ValueError
        On zero / non-finite vectors, ``direction . normal <= 0`` or ``mu < 0``.
    """

    normal: tuple[float, float]
    origin_m: tuple[float, float]
    direction: tuple[float, float]
    mu: float = 0.3

    def __post_init__(self):
        n = _unit2("normal", self.normal)
        _vec2("origin_m", self.origin_m)
        d = _unit2("direction", self.direction)
        as_real("mu", self.mu, NONNEG)
        if float(n @ d) <= 1e-12:
            raise ValueError(f"direction must satisfy direction . normal > 0, got "
                             f"direction={self.direction!r}, normal={self.normal!r}")

    @property
    def unit_normal(self) -> np.ndarray:
        """Unit normal ``n`` (-)."""
        return _unit2("normal", self.normal)

    @property
    def unit_tangent(self) -> np.ndarray:
        """Unit tangent ``t = n`` rotated by +90 degrees (-)."""
        n = self.unit_normal
        return np.array([-n[1], n[0]])

    @property
    def unit_direction(self) -> np.ndarray:
        """Unit stage travel direction (-)."""
        return _unit2("direction", self.direction)

    def point_m(self, stage_m: float) -> np.ndarray:
        """Reference point ``q(p) = origin + p direction`` (m) of the face at stage ``p`` (m)."""
        return np.asarray(self.origin_m, dtype=float) + float(stage_m) * self.unit_direction


@dataclass(frozen=True)
class ContactState:
    """History variables of a contact sequence (small, JSON-friendly).

    Parameters
    ----------
    mode : str
        ``"free"``, ``"stick"`` or ``"slip"``.
    anchor_m : float
        Face-tangential coordinate ``xi = t . (r - q(p))`` (m) of the stuck tip point
        (meaningful in stick / slip; 0 in free).
    """

    mode: str = "free"
    anchor_m: float = 0.0

    def __post_init__(self):
        if self.mode not in _MODES:
            raise ValueError(f"mode must be one of {_MODES}, got {self.mode!r}")
        as_real("anchor_m", self.anchor_m)

    def to_dict(self) -> dict:
        """Plain ``dict`` for JSON serialisation."""
        return {"mode": self.mode, "anchor_m": float(self.anchor_m)}

    @classmethod
    def from_dict(cls, data: dict) -> "ContactState":
        """Inverse of :meth:`to_dict`."""
        return cls(mode=str(data["mode"]), anchor_m=float(data["anchor_m"]))


@dataclass(frozen=True)
class ContactResult:
    """Outcome of one quasi-static contact step.

    Attributes
    ----------
    state : ContactState
        State to pass to the next step.
    force_on_tip_N : numpy.ndarray, shape (2,)
        Force (N) the face exerts on the tip (the sensor on the face feels minus this).
    centreline_m : numpy.ndarray, shape (n_points, 2)
        Rod centreline (m), base first.
    tip_m : numpy.ndarray, shape (2,)
        Tip position (m).
    gap_m : float
        Normal gap ``n . (tip - q(p))`` (m): >= 0 when free, ~0 in contact.
    """

    state: ContactState
    force_on_tip_N: np.ndarray = field(repr=False)
    centreline_m: np.ndarray = field(repr=False)
    tip_m: np.ndarray = field(repr=False)
    gap_m: float = 0.0


class _NoConvergence(Exception):
    pass


class RodContactSolver:
    """Quasi-static frictional contact of the rod tip with a moving straight face.

    Parameters
    ----------
    length_m : float
        Rod length ``L`` (m), > 0.
    ei_Nm2 : float
        Bending stiffness ``EI`` (N m^2), > 0.
    face : ContactFace
        The rigid face and its stage kinematics.
    stiffening_m : float, optional
        Curvature-stiffening length ``a`` (m), see :func:`cantilever_shape`.
    n_points : int, optional
        Number of centreline points returned per step (>= 2).
    n_segments : int, optional
        Number of rod segments; must be a multiple of ``n_points - 1``.  Default: the smallest
        multiple of ``n_points - 1`` that is >= 100 (second-order model; relative force error
        ~5e-5 at N = 100 for the typical bench sequence, scaling as 1/N^2).  With
        ``n_segments == n_points - 1`` the centreline points are exactly ``L/(n_points-1)``
        apart; otherwise they are every
        ``n_segments/(n_points-1)``-th node of the discrete rod.
    tol : float, optional
        Newton tolerance on the angle update (rad) and on the relative multiplier update.
        The converged error is ~tol^2, i.e. far below round-off for the default 1e-10.
    max_iter : int, optional
        Newton iterations per attempt before sub-stepping the constraint.

    Notes
    -----
    Return mapping of :meth:`step` at stage ``p`` (face point ``q``, normal ``n``, tangent
    ``t``, unloaded tip ``r0 = (L, 0)``):

    1. If ``n . (r0 - q) >= 0`` the unloaded rod does not penetrate: **free** (zero force).
    2. Otherwise, from free the anchor is ``t . (r0 - q)`` (first touch), else the state's
       anchor.  **Stick trial**: tip pinned at ``q + anchor t``, Newton on the bordered KKT
       system whose multipliers are the tip force ``F = ln n + lt t``.
    3. If ``ln > 0`` and ``|lt| <= mu ln``: **stick**.  Otherwise the trial force is outside
       the friction cone (this includes ``ln <= 0``: the rod cannot separate because its
       unloaded tip would penetrate the face, so it slides instead), or the pin is out of
       reach of the inextensible rod: **slip** with ``F = ln (n + sign(lt) mu t)`` and the tip
       on the face line; the new anchor is the tip's face coordinate.
    4. If the slip equilibrium has ``ln <= 0`` the contact is released and re-established at
       this step as a first touch (a :class:`RuntimeError` is raised if that fails too).

    Newton is warm-started from the previous solution held by the solver; results depend on
    ``(stage_m, state)`` only (to ~1e-12 relative) as long as the equilibrium branch is
    unique, and replaying the same calls in a fresh solver is bit-identical.  Stuck
    configurations in which the unloaded tip would be clear of the face are released (rule 1).
    """

    def __init__(self, length_m, ei_Nm2, face: ContactFace, *, stiffening_m=0.0, n_points=101,
                 n_segments=None, tol=1e-10, max_iter=30):
        self.length_m = as_real("length_m", length_m, POSITIVE)
        self.ei_Nm2 = as_real("ei_Nm2", ei_Nm2, POSITIVE)
        if not isinstance(face, ContactFace):
            raise ValueError(f"face must be a ContactFace, got {type(face).__name__}")
        self.face = face
        self.stiffening_m = as_real("stiffening_m", stiffening_m, NONNEG)
        self.n_points = _n_points(n_points)
        m_out = self.n_points - 1
        if n_segments is None:
            n_segments = m_out * max(1, int(math.ceil(_MIN_SEGMENTS_CONTACT / m_out)))
        if (isinstance(n_segments, bool) or not isinstance(n_segments, (int, np.integer))
                or n_segments < 1 or n_segments % m_out):
            raise ValueError(f"n_segments must be a positive multiple of n_points - 1 = {m_out}, "
                             f"got {n_segments!r}")
        self.n_segments = int(n_segments)
        self.tol = as_real("tol", tol, POSITIVE)
        if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) \
                or max_iter < 1:
            raise ValueError(f"max_iter must be a positive integer, got {max_iter!r}")
        self.max_iter = int(max_iter)

        self._rod = _Rod(self.length_m, self.ei_Nm2, self.n_segments, self.stiffening_m)
        self._stride = self.n_segments // m_out
        self._n = face.unit_normal
        self._t = face.unit_tangent
        self._dir = face.unit_direction
        self._origin = np.asarray(face.origin_m, dtype=float)
        self._mu = float(face.mu)
        self._r0 = np.array([self.length_m, 0.0])
        self._force_scale = self.ei_Nm2 / self.length_m ** 2
        self._reset_warm()

    # ---------------------------------------------------------------------------------------
    def _reset_warm(self):
        self._theta = np.zeros(self.n_segments)
        self._lam = np.zeros(2)
        self._straight = True

    def _linear_guess(self, pin: np.ndarray) -> np.ndarray:
        """Angles of the linear cantilever shape whose tip is near ``pin``.

        The straight rod is a singular starting point for a pinned tip (the axial constraint
        row vanishes), so a first touch starts from the cubic beam deflection
        ``y = d (3 L s^2 - s^3) / (2 L^3)`` with ``d`` from the lateral tip displacement, or
        from the axial shortening ``3 d^2 / (5 L)`` if that is larger (buckling toward +y).
        """
        L = self.length_m
        u = pin - self._r0
        d_short = math.sqrt(max(-u[0], 0.0) * 5.0 * L / 3.0)
        d = u[1] if abs(u[1]) >= d_short else math.copysign(d_short, u[1] if u[1] else 1.0)
        s = (np.arange(self.n_segments) + 0.5) * self._rod.h
        return np.arctan(3.0 * d * (2.0 * L * s - s * s) / (2.0 * L ** 3))

    def initial_state(self) -> ContactState:
        """The free (unloaded, out-of-contact) state."""
        return ContactState("free", 0.0)

    # ---------------------------------------------------------------------------------------
    def _newton_stick(self, target, theta, lam):
        """Tip pinned at ``target``; unknowns angles and tip force ``lam`` (2,)."""
        rod = self._rod
        h = rod.h
        theta = theta.copy()
        lx, ly = float(lam[0]), float(lam[1])
        tx, ty = float(target[0]), float(target[1])
        lam_tol = self.tol * (abs(lx) + abs(ly) + self._force_scale)
        rhs = np.empty((rod.n, 3), order="F")
        for _ in range(self.max_iter):
            c = np.cos(theta)
            s = np.sin(theta)
            grad, diag, off = rod.bending(theta)
            grad += h * (lx * s - ly * c)
            diag += h * (lx * c + ly * s)
            rcx = h * c.sum() - tx
            rcy = h * s.sum() - ty
            hs = h * s
            hc = h * c
            rhs[:, 0] = grad
            rhs[:, 1] = hs
            rhs[:, 2] = -hc
            x = _tri_solve(diag, off, rhs)
            a, z1, z2 = x[:, 0], x[:, 1], x[:, 2]
            # constraint rows: W = [-h s; h c]
            w11 = -hs @ z1
            w12 = -hs @ z2
            w21 = hc @ z1
            w22 = hc @ z2
            b1 = rcx + hs @ a
            b2 = rcy - hc @ a
            det = w11 * w22 - w12 * w21
            if not math.isfinite(det) or det == 0.0:
                raise _NoConvergence
            dlx = (b1 * w22 - b2 * w12) / det
            dly = (w11 * b2 - w21 * b1) / det
            dth = -a - z1 * dlx - z2 * dly
            smax = float(np.max(np.abs(dth)))
            if not math.isfinite(smax):
                raise _NoConvergence
            if smax > 0.5:
                f = 0.5 / smax
                dth *= f
                dlx *= f
                dly *= f
            theta += dth
            lx += dlx
            ly += dly
            if smax < self.tol and abs(dlx) + abs(dly) < lam_tol:
                return theta, np.array([lx, ly])
            lam_tol = self.tol * (abs(lx) + abs(ly) + self._force_scale)
        raise _NoConvergence

    def _newton_slip(self, offset, dvec, theta, lam_n):
        """Tip on the line ``n . r = offset`` with force ``lam_n * dvec``."""
        rod = self._rod
        h = rod.h
        theta = theta.copy()
        nx, ny = float(self._n[0]), float(self._n[1])
        dx, dy = float(dvec[0]), float(dvec[1])
        ln = float(lam_n)
        rhs = np.empty((rod.n, 2), order="F")
        for _ in range(self.max_iter):
            c = np.cos(theta)
            s = np.sin(theta)
            grad, diag, off = rod.bending(theta)
            fx, fy = ln * dx, ln * dy
            grad += h * (fx * s - fy * c)
            diag += h * (fx * c + fy * s)
            rc = h * (nx * c.sum() + ny * s.sum()) - offset
            rhs[:, 0] = grad
            rhs[:, 1] = h * (dx * s - dy * c)
            x = _tri_solve(diag, off, rhs)
            a, z = x[:, 0], x[:, 1]
            w = h * (ny * c - nx * s)
            wz = float(w @ z)
            if not math.isfinite(wz) or wz == 0.0:
                raise _NoConvergence
            dln = (rc - float(w @ a)) / wz
            dth = -a - z * dln
            smax = float(np.max(np.abs(dth)))
            if not math.isfinite(smax):
                raise _NoConvergence
            if smax > 0.5:
                f = 0.5 / smax
                dth *= f
                dln *= f
            theta += dth
            ln += dln
            if smax < self.tol and abs(dln) < self.tol * (abs(ln) + self._force_scale):
                return theta, ln
        raise _NoConvergence

    def _solve_stick(self, target, theta, lam):
        try:
            return self._newton_stick(target, theta, lam)
        except (_NoConvergence, np.linalg.LinAlgError):
            pass
        tip0 = self._rod.tip(theta)
        for n_sub in (4, 16, 64):  # deterministic sub-stepping of the pin position
            th, lm = theta, lam
            try:
                for k in range(1, n_sub + 1):
                    th, lm = self._newton_stick(tip0 + (target - tip0) * (k / n_sub), th, lm)
                return th, lm
            except (_NoConvergence, np.linalg.LinAlgError):
                continue
        return None

    def _solve_slip(self, offset, dvec, theta, lam_n):
        try:
            return self._newton_slip(offset, dvec, theta, lam_n)
        except (_NoConvergence, np.linalg.LinAlgError):
            pass
        off0 = float(self._n @ self._rod.tip(theta))
        for n_sub in (4, 16, 64):
            th, ln = theta, lam_n
            try:
                for k in range(1, n_sub + 1):
                    th, ln = self._newton_slip(off0 + (offset - off0) * (k / n_sub), dvec, th, ln)
                return th, ln
            except (_NoConvergence, np.linalg.LinAlgError):
                continue
        return None

    def _contact(self, stage_m, q, anchor):
        """Stick trial + slip correction.  Returns a result tuple or ``None`` on release."""
        n, t, mu = self._n, self._t, self._mu
        pin = q + anchor * t
        theta0, lam0 = self._theta, self._lam
        if self._straight:
            theta0 = self._linear_guess(pin)
        reachable = float(np.hypot(*pin)) < self.length_m * (1.0 - 1e-12)
        stick = self._solve_stick(pin, theta0, lam0) if reachable else None
        if stick is not None:
            th, lam = stick
            ln = float(n @ lam)
            lt = float(t @ lam)
            if ln > 0.0 and abs(lt) <= mu * ln:
                return "stick", anchor, th, lam
            if ln <= 0.0 and lt == 0.0:
                return None
            # outside the friction cone (including ln <= 0 while the unloaded rod penetrates
            # the face): slip, with friction opposing the trial tangential force's reversal
            sigma = 1.0 if lt > 0.0 else -1.0
            if ln > 0.0:
                th_start, ln_start = th, ln
            else:  # restart from the previous equilibrium
                th_start, ln_start = theta0, max(float(n @ lam0), self._force_scale)
        else:
            if reachable:
                _logger.debug("stick trial did not converge at stage_m=%r; trying slip", stage_m)
            tp = float(t @ pin)
            sigma = 1.0 if tp >= 0.0 else -1.0
            th_start = theta0
            ln_start = max(float(n @ lam0), self._force_scale)
        dvec = n + sigma * mu * t
        slip = self._solve_slip(float(n @ q), dvec, th_start, ln_start)
        if slip is None and stick is not None and th_start is not theta0:
            slip = self._solve_slip(float(n @ q), dvec, theta0,
                                    max(float(n @ lam0), self._force_scale))
        if slip is None:
            raise RuntimeError(f"RodContactSolver.step: slip equilibrium did not converge at "
                               f"stage_m={stage_m!r}")
        th, ln = slip
        if ln <= 0.0:
            return None
        tip = self._rod.tip(th)
        new_anchor = float(t @ (tip - q))
        if mu > 0.0 and (new_anchor - anchor) * sigma > 1e-12 * self.length_m:
            _logger.debug("slip at stage_m=%r moved the tip along the friction force", stage_m)
        return "slip", new_anchor, th, ln * dvec

    def _free_result(self, q) -> ContactResult:
        self._reset_warm()
        pts = np.zeros((self.n_points, 2))
        pts[:, 0] = np.linspace(0.0, self.length_m, self.n_points)
        tip = pts[-1].copy()
        return ContactResult(ContactState("free", 0.0), np.zeros(2), pts, tip,
                             float(self._n @ (tip - q)))

    def step(self, stage_m: float, state: ContactState) -> ContactResult:
        """Advance the quasi-static sequence to stage position ``stage_m``.

        Parameters
        ----------
        stage_m : float
            Stage position ``p`` (m) along the face's travel direction.
        state : ContactState
            State returned by the previous step (or :meth:`initial_state`).

        Returns
        -------
        ContactResult
            New state, tip force (N), centreline (m), tip (m) and gap (m).

        Raises
        ------
        ValueError
            On a non-finite ``stage_m`` or a ``state`` that is not a :class:`ContactState`.
        RuntimeError
            If the equilibrium does not converge or no admissible contact state exists.
        """
        stage_m = as_real("stage_m", stage_m)
        if not isinstance(state, ContactState):
            raise ValueError(f"state must be a ContactState, got {type(state).__name__}")
        q = self._origin + stage_m * self._dir
        n, t = self._n, self._t
        g0 = float(n @ (self._r0 - q))
        if g0 >= 0.0:
            return self._free_result(q)

        saved = (self._theta, self._lam, self._straight)
        try:
            first = state.mode == "free"
            if first:
                self._reset_warm()
                anchor = float(t @ (self._r0 - q))
            else:
                anchor = float(state.anchor_m)
            out = self._contact(stage_m, q, anchor)
            if out is None and not first:
                _logger.debug("release with penetrating unloaded tip at stage_m=%r: re-touch",
                              stage_m)
                self._reset_warm()
                out = self._contact(stage_m, q, float(t @ (self._r0 - q)))
            if out is None:
                raise RuntimeError(f"RodContactSolver.step: no admissible contact state "
                                   f"(normal force <= 0 while penetrating) at stage_m={stage_m!r}")
        except Exception:
            self._theta, self._lam, self._straight = saved
            raise
        mode, anchor, theta, force = out
        self._theta, self._lam = theta, force
        self._straight = False
        nodes = self._rod.nodes(theta)
        tip = nodes[-1].copy()
        pts = nodes[:: self._stride] if self._stride > 1 else nodes
        return ContactResult(ContactState(mode, anchor), np.array(force, dtype=float), pts, tip,
                             float(n @ (tip - q)))
