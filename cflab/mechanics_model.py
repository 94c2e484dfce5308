"""A fast forward model of the clamped shaft for estimators that run in the loop.

Real code (the physics estimators of :mod:`cflab.models.zoo`) needs the elastica thousands of
times per second; the twin's validated solver (:func:`cflab.sim.catheter.cantilever_shape`,
Richardson-extrapolated Newton on 512+ segments) takes ~2 ms a call. This module is the fast
counterpart, a different algorithm for a different job, and it is *real code*: it does not
import the twin (layers in ``pyproject.toml``) and the twin does not use it.

Model (same as the twin's): planar inextensible elastica of length ``L`` clamped at the origin
with tangent +x, bending moment ``M = EI·κ·(1 + a|κ|)`` (``a = stiffening_m``), dead tip force
``F = (fx, fy)``. Along the rod ``M(s) = (r(L) − r(s)) × F`` so

    θ' = κ0 + κ(M),   M' = fx·sinθ − fy·cosθ,   x' = cosθ,   y' = sinθ,
    θ(0) = 0,    M(L) = 0 (free tip),

with ``κ0`` the shaft's natural curvature (0 for a straight shaft; a knob-deflected shaft is an
arc, the 3D twin's pre-bend model ``M = M(κ − κ0)``).

**Shooting** on the base moment ``m0 = M(0)``: fixed-step RK4 (``n_steps`` steps) from the
clamp, Newton on ``M(L) = 0`` with the exact derivative from the variational equations, load
continuation only when the cold Newton fails. The same variational equations give the
sensitivities of every node to ``fx`` and ``fy`` (``d r / d F`` at fixed ``M(L) = 0``), which is
what a Gauss–Newton inverse solver needs — no finite differences. Compiled with numba
(``cache=True``); agreement with the exact solution is checked in ``tests/test_zoo.py``
(< 1e-5 L for F L²/EI ≤ 5 with the default 64 steps).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from cflab._validation import NONNEG, POSITIVE, as_real

__all__ = ["RodShape", "solve_rod", "rod_shape", "DEFAULT_STEPS"]

#: RK4 steps along the rod (nodes = steps + 1).
DEFAULT_STEPS = 64


@numba.njit(cache=True, inline="always")
def _kappa(m, ei, a):
    """Curvature and dκ/dM for the moment ``m``."""
    if a == 0.0:
        return m / ei, 1.0 / ei
    am = abs(m)
    k = (-1.0 + math.sqrt(1.0 + 4.0 * a * am / ei)) / (2.0 * a)
    if m < 0.0:
        k = -k
    return k, 1.0 / (ei * (1.0 + 2.0 * a * abs(k)))


@numba.njit(cache=True)
def _rhs(st, fx, fy, ei, a, k0, out):
    # st: 0 θ, 1 M, 2 x, 3 y, then for q in (m0, fx, fy): δθ, δM, δx, δy at 4 + 4q
    th, m = st[0], st[1]
    c, s = math.cos(th), math.sin(th)
    k, dk = _kappa(m, ei, a)
    out[0] = k0 + k
    out[1] = fx * s - fy * c
    out[2] = c
    out[3] = s
    g = fx * c + fy * s
    for q in range(3):
        b = 4 + 4 * q
        dth, dm = st[b], st[b + 1]
        out[b] = dk * dm
        out[b + 1] = g * dth
        if q == 1:
            out[b + 1] += s
        elif q == 2:
            out[b + 1] -= c
        out[b + 2] = -s * dth
        out[b + 3] = c * dth


@numba.njit(cache=True)
def _integrate(m0, fx, fy, length, ei, a, k0, n, nodes, sens):
    """RK4 from the clamp; fills nodes (n+1, 3: x, y, θ) and sens (n+1, 3 params, 3: x, y, θ).

    Returns (M(L), dM(L)/dm0, dM(L)/dfx, dM(L)/dfy).
    """
    h = length / n
    st = np.zeros(16)
    st[1] = m0
    st[5] = 1.0  # δM/δm0 at the clamp
    k1 = np.empty(16)
    k2 = np.empty(16)
    k3 = np.empty(16)
    k4 = np.empty(16)
    tmp = np.empty(16)
    for q in range(3):
        sens[0, q, 0] = 0.0
        sens[0, q, 1] = 0.0
        sens[0, q, 2] = 0.0
    nodes[0, 0] = 0.0
    nodes[0, 1] = 0.0
    nodes[0, 2] = 0.0
    for i in range(n):
        _rhs(st, fx, fy, ei, a, k0, k1)
        for j in range(16):
            tmp[j] = st[j] + 0.5 * h * k1[j]
        _rhs(tmp, fx, fy, ei, a, k0, k2)
        for j in range(16):
            tmp[j] = st[j] + 0.5 * h * k2[j]
        _rhs(tmp, fx, fy, ei, a, k0, k3)
        for j in range(16):
            tmp[j] = st[j] + h * k3[j]
        _rhs(tmp, fx, fy, ei, a, k0, k4)
        for j in range(16):
            st[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        nodes[i + 1, 0] = st[2]
        nodes[i + 1, 1] = st[3]
        nodes[i + 1, 2] = st[0]
        for q in range(3):
            b = 4 + 4 * q
            sens[i + 1, q, 0] = st[b + 2]
            sens[i + 1, q, 1] = st[b + 3]
            sens[i + 1, q, 2] = st[b]
    return st[1], st[5], st[9], st[13]


@numba.njit(cache=True)
def _newton(m0, fx, fy, length, ei, a, k0, n, nodes, sens, tol, max_iter):
    """Newton on M(L) = 0 from ``m0``; returns (m0, converged, dML/dm0, dML/dfx, dML/dfy)."""
    scale = math.hypot(fx, fy) * length + 1e-300
    ml, d0, dfx, dfy = _integrate(m0, fx, fy, length, ei, a, k0, n, nodes, sens)
    for _ in range(max_iter):
        if abs(ml) <= tol * scale:
            return m0, True, d0, dfx, dfy
        if d0 == 0.0 or not math.isfinite(ml):
            return m0, False, d0, dfx, dfy
        step = -ml / d0
        cap = 0.5 * scale + 1e-12
        if abs(step) > cap:
            step = cap if step > 0 else -cap
        m_new = m0 + step
        ml_new, d0n, dfxn, dfyn = _integrate(m_new, fx, fy, length, ei, a, k0, n, nodes, sens)
        halve = 0
        while (not math.isfinite(ml_new) or abs(ml_new) > abs(ml)) and halve < 20:
            step *= 0.5
            m_new = m0 + step
            ml_new, d0n, dfxn, dfyn = _integrate(m_new, fx, fy, length, ei, a, k0, n, nodes, sens)
            halve += 1
        m0, ml, d0, dfx, dfy = m_new, ml_new, d0n, dfxn, dfyn
    return m0, abs(ml) <= tol * scale, d0, dfx, dfy


@numba.njit(cache=True)
def _solve(fx, fy, length, ei, a, k0, n, m0_guess, use_guess, nodes, sens, tol):
    if fx == 0.0 and fy == 0.0:
        # unloaded: the natural shape (a straight rod, or an arc of curvature k0), M ≡ 0; the
        # sensitivities are the variational equations' at F = 0
        _ml, d0, dfx, dfy = _integrate(0.0, 0.0, 0.0, length, ei, a, k0, n, nodes, sens)
        return 0.0, True, d0, dfx, dfy
    m0 = m0_guess if use_guess else fy * length  # small-deflection guess
    m0, ok, d0, dfx, dfy = _newton(m0, fx, fy, length, ei, a, k0, n, nodes, sens, tol, 30)
    if ok:
        return m0, ok, d0, dfx, dfy
    # load continuation from zero (the branch continuous from the unloaded rod)
    alpha = math.hypot(fx, fy) * length * length / ei
    k_steps = max(2, int(math.ceil(alpha / 0.5)))
    m0 = 0.0
    for k in range(1, k_steps + 1):
        lam = k / k_steps
        m0, ok, d0, dfx, dfy = _newton(m0 if k > 1 else fy * length * lam, fx * lam, fy * lam,
                                       length, ei, a, k0, n, nodes, sens, tol, 40)
    return m0, ok, d0, dfx, dfy


class RodShape:
    """Result of :func:`solve_rod`.

    Attributes
    ----------
    nodes_m : (n+1, 2) ndarray
        Centreline nodes from the clamp (0, 0) to the tip, equally spaced in arc length, m.
    theta_rad : (n+1,) ndarray
        Tangent angle at each node, rad.
    dnodes_dF : (n+1, 2, 2) ndarray
        ``d nodes[i, c] / d F[p]`` (m/N), ``p`` = 0 for fx, 1 for fy.
    dtheta_dF : (n+1, 2) ndarray
        ``d θ_i / d F[p]`` (rad/N).
    base_moment_Nm : float
        ``M(0)`` (a warm start for the next solve).
    converged : bool
    """

    __slots__ = ("nodes_m", "theta_rad", "dnodes_dF", "dtheta_dF", "base_moment_Nm", "converged")

    def __init__(self, nodes_m, theta_rad, dnodes_dF, dtheta_dF, base_moment_Nm, converged):
        self.nodes_m = nodes_m
        self.theta_rad = theta_rad
        self.dnodes_dF = dnodes_dF
        self.dtheta_dF = dtheta_dF
        self.base_moment_Nm = base_moment_Nm
        self.converged = converged

    @property
    def tip_m(self) -> np.ndarray:
        return self.nodes_m[-1]


def solve_rod(length_m: float, ei_Nm2: float, tip_force_N, *, stiffening_m: float = 0.0,
              kappa0_per_m: float = 0.0, n_steps: int = DEFAULT_STEPS,
              m0_guess: float | None = None, tol: float = 1e-12) -> RodShape:
    """Shape of the clamped elastica under a dead tip force, with its force sensitivities.

    No argument checks beyond ``float`` conversion (this is the inner loop of the inverse
    solvers); :func:`rod_shape` is the checked front door.

    Parameters
    ----------
    length_m, ei_Nm2 : float
        Length (m) and small-curvature stiffness EI (N m²).
    tip_force_N : (2,) array_like
        ``(fx, fy)``, N (+y bends toward +y).
    stiffening_m : float
        ``a`` in ``M = EI κ (1 + a|κ|)``.
    kappa0_per_m : float
        Natural (unloaded) curvature ``κ0``, 1/m: the moment bends ``κ − κ0``.
    n_steps : int
        RK4 steps (64: < 1e-5 L against the exact elastica up to F L²/EI = 5).
    m0_guess : float, optional
        Base moment to start Newton from (the previous frame's ``base_moment_Nm``).
    tol : float
        Newton tolerance on ``|M(L)| / (|F| L)``.

    Raises
    ------
    RuntimeError
        If neither the warm/cold Newton nor the load continuation converges.
    """
    fx, fy = float(tip_force_N[0]), float(tip_force_N[1])
    n = int(n_steps)
    nodes = np.empty((n + 1, 3))
    sens = np.empty((n + 1, 3, 3))
    length, ei, a, k0 = float(length_m), float(ei_Nm2), float(stiffening_m), float(kappa0_per_m)
    m0, ok, d0, dfx, dfy = _solve(fx, fy, length, ei, a, k0, n,
                                  0.0 if m0_guess is None else float(m0_guess),
                                  m0_guess is not None, nodes, sens, tol)
    if not ok:
        raise RuntimeError(f"solve_rod: shooting did not converge for tip_force_N={[fx, fy]}")
    # total derivative at fixed M(L) = 0: d/dF = ∂/∂F + ∂/∂m0 · dm0/dF, dm0/dF = −dML/dF / dML/dm0
    g = np.array([-dfx / d0, -dfy / d0])
    tot = sens[:, 1:3, :] + g[None, :, None] * sens[:, 0:1, :]  # (n+1, p, c)
    dnodes = np.ascontiguousarray(np.transpose(tot[:, :, :2], (0, 2, 1)))
    return RodShape(nodes[:, :2].copy(), nodes[:, 2].copy(), dnodes, tot[:, :, 2].copy(), m0,
                    True)


def rod_shape(length_m, ei_Nm2, tip_force_N, n_points: int = 101, *, stiffening_m=0.0,
              kappa0_per_m=0.0, n_steps: int | None = None) -> np.ndarray:
    """Checked convenience wrapper: ``(n_points, 2)`` centreline nodes (m), clamp first.

    ``n_points − 1`` RK4 steps are used unless ``n_steps`` is given (then ``n_steps`` must be a
    multiple of ``n_points − 1``).
    """
    length_m = as_real("length_m", length_m, POSITIVE)
    ei_Nm2 = as_real("ei_Nm2", ei_Nm2, POSITIVE)
    stiffening_m = as_real("stiffening_m", stiffening_m, NONNEG)
    kappa0_per_m = as_real("kappa0_per_m", kappa0_per_m)
    f = np.asarray(tip_force_N, dtype=float)
    if f.shape != (2,) or not np.all(np.isfinite(f)):
        raise ValueError(f"tip_force_N must be a finite 2-vector, got {tip_force_N!r}")
    m = int(n_points) - 1
    if m < 1:
        raise ValueError(f"n_points must be >= 2, got {n_points!r}")
    steps = n_steps or max(m, DEFAULT_STEPS // m * m or m)
    if steps % m:
        raise ValueError(f"n_steps={steps} must be a multiple of n_points - 1 = {m}")
    shape = solve_rod(length_m, ei_Nm2, f, stiffening_m=stiffening_m, kappa0_per_m=kappa0_per_m,
                      n_steps=steps)
    return shape.nodes_m[:: steps // m].copy()
