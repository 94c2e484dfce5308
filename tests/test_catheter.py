"""Tests of cflab.sim.catheter against independent elastica solutions.

References used here do not share code with the library:

* shooting: ``solve_ivp`` (DOP853, rtol 1e-11) on (theta, theta', x, y) with a root find on
  theta'(0) such that theta'(L) = 0, continued in the load from zero so that compressive cases
  follow the branch continuous from the unloaded rod;
* the closed-form elliptic-integral solution of the cantilever under a lateral tip load;
* linear (Euler-Bernoulli) beam theory for small loads.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, newton
from scipy.special import ellipe, ellipeinc, ellipk, ellipkinc

from cflab.sim.catheter import (
    ContactFace,
    ContactResult,
    ContactState,
    RodContactSolver,
    cantilever_shape,
)

L_M = 0.065          # typical distal shaft length (m)
EI_NM2 = 4.3e-4      # typical bending stiffness (N m^2)
LOADS = (0.5, 1.0, 2.0, 5.0, 10.0)                  # F L^2 / EI
ANGLES_DEG = (90.0, 30.0, 60.0, 120.0, 135.0, 150.0, -45.0)


# --------------------------------------------------------------------------------------------
# independent references (dimensionless: L = 1, EI = 1)
# --------------------------------------------------------------------------------------------
def _integrate(k0, fx, fy, stiffening=0.0, dense=False):
    def rhs(_s, y):
        theta, kappa = y[0], y[1]
        stiff = 1.0 + 2.0 * stiffening * abs(kappa)  # dM/dkappa / EI
        return [kappa, (fx * math.sin(theta) - fy * math.cos(theta)) / stiff,
                math.cos(theta), math.sin(theta)]

    return solve_ivp(rhs, (0.0, 1.0), [0.0, k0, 0.0, 0.0], method="DOP853", rtol=1e-11,
                     atol=1e-13, dense_output=dense)


def shooting_sweep(angle_deg, loads, stiffening=0.0):
    """Tip (x, y)/L and theta'(0) L for increasing loads along the zero-load branch."""
    a = math.radians(angle_deg)
    targets = sorted(loads)
    out = {}
    k_prev = k_prev2 = 0.0
    alpha = 0.0
    da = 0.25
    while targets:
        alpha = min(alpha + da, targets[0])
        fx, fy = alpha * math.cos(a), alpha * math.sin(a)
        guess = 2.0 * k_prev - k_prev2 if alpha > da else k_prev

        def end_moment(k0):
            return _integrate(k0, fx, fy, stiffening).y[1, -1]

        k0 = newton(end_moment, guess, x1=guess + 1e-3, tol=1e-13, maxiter=100)
        k_prev2, k_prev = k_prev, k0
        if math.isclose(alpha, targets[0]):
            sol = _integrate(k0, fx, fy, stiffening)
            out[targets.pop(0)] = (sol.y[2, -1], sol.y[3, -1], k0)
    return out


def elliptic_lateral(alpha):
    """Closed-form tip (x, y)/L of a cantilever with a lateral dead tip load P L^2/EI = alpha."""
    def mismatch(tip_angle):
        k = math.sin(math.pi / 4 + tip_angle / 2)
        phi1 = math.asin(1.0 / (k * math.sqrt(2.0)))
        return ellipk(k * k) - ellipkinc(phi1, k * k) - math.sqrt(alpha)

    tip_angle = brentq(mismatch, 1e-9, math.pi / 2 - 1e-12, xtol=1e-15)
    k = math.sin(math.pi / 4 + tip_angle / 2)
    m = k * k
    phi1 = math.asin(1.0 / (k * math.sqrt(2.0)))
    x = math.sqrt(2.0 * math.sin(tip_angle) / alpha)
    y = 1.0 - 2.0 * (ellipe(m) - ellipeinc(phi1, m)) / math.sqrt(alpha)
    return x, y


@pytest.fixture(scope="module")
def shooting_refs():
    return {ang: shooting_sweep(ang, LOADS) for ang in ANGLES_DEG}


def _force(alpha, angle_deg, length_m=L_M, ei=EI_NM2):
    a = math.radians(angle_deg)
    mag = alpha * ei / length_m ** 2
    return np.array([mag * math.cos(a), mag * math.sin(a)])


# --------------------------------------------------------------------------------------------
# cantilever_shape
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("angle_deg", ANGLES_DEG)
def test_tip_matches_shooting(angle_deg, shooting_refs):
    for alpha in LOADS:
        x_ref, y_ref, _ = shooting_refs[angle_deg][alpha]
        pts = cantilever_shape(L_M, EI_NM2, _force(alpha, angle_deg), 101)
        err = float(np.hypot(*(pts[-1] / L_M - [x_ref, y_ref])))
        assert err < 1e-3, (angle_deg, alpha, err)
        assert err < 1e-7, (angle_deg, alpha, err)  # what the method actually achieves


def test_compressive_branch_is_continuous_from_zero_load(shooting_refs):
    # at 150 deg and F L^2/EI = 10 the zero-load branch curls the tip past the base line;
    # a different (e.g. mirrored) equilibrium would put the tip at y < 0
    x_ref, y_ref, _ = shooting_refs[150.0][10.0]
    assert x_ref < 0.0 < y_ref
    tips = [cantilever_shape(1.0, 1.0, _force(a, 150.0, 1.0, 1.0), 11)[-1] for a in LOADS]
    tips = np.array(tips)
    assert np.all(tips[:, 1] > 0.0)
    assert np.allclose(tips[-1], [x_ref, y_ref], atol=1e-7)


def test_reference_constants_match_closed_form():
    # Bisshopp & Drucker (1945) lateral tip load, verified here against elliptic integrals
    for alpha, x_tab, y_tab in TABLE:
        x, y = elliptic_lateral(alpha)
        assert abs(x - x_tab) < 6e-5 and abs(y - y_tab) < 6e-5, (alpha, x, y)


# alpha = P L^2/EI, (L - Delta)/L, delta/L   (4 decimals, checked against elliptic integrals and
# shooting; the brief's values 0.9442, 0.7466 and 0.4592 for alpha = 1, 3, 10 are not consistent
# with either and are replaced by 0.9436, 0.7456 and 0.4450)
TABLE = [
    (1.0, 0.9436, 0.3017),
    (2.0, 0.8394, 0.4935),
    (3.0, 0.7456, 0.6033),
    (4.0, 0.6711, 0.6700),
    (5.0, 0.6124, 0.7138),
    (10.0, 0.4450, 0.8106),
]


@pytest.mark.parametrize("alpha, x_tab, y_tab", TABLE)
def test_classical_lateral_table(alpha, x_tab, y_tab):
    tip = cantilever_shape(L_M, EI_NM2, _force(alpha, 90.0), 51)[-1] / L_M
    assert round(tip[0], 3) == round(x_tab, 3)
    assert round(tip[1], 3) == round(y_tab, 3)
    x, y = elliptic_lateral(alpha)
    assert abs(tip[0] - x) < 1e-7 and abs(tip[1] - y) < 1e-7


def test_shooting_agrees_with_elliptic(shooting_refs):
    for alpha in LOADS:
        x, y = elliptic_lateral(alpha)
        xs, ys, _ = shooting_refs[90.0][alpha]
        assert abs(xs - x) < 1e-9 and abs(ys - y) < 1e-9


def test_small_load_matches_linear_beam_theory():
    f = 1e-3 * EI_NM2 / L_M ** 2
    tip = cantilever_shape(L_M, EI_NM2, [0.0, f], 101)[-1]
    delta_lin = f * L_M ** 3 / (3 * EI_NM2)
    assert tip[1] == pytest.approx(delta_lin, rel=1e-5)
    # inextensible: axial shortening 3 delta^2 / (5 L) (second order)
    assert L_M - tip[0] == pytest.approx(3 * delta_lin ** 2 / (5 * L_M), rel=1e-3)
    tip_down = cantilever_shape(L_M, EI_NM2, [0.0, -f], 101)[-1]
    assert tip_down[1] == pytest.approx(-delta_lin, rel=1e-5)


@pytest.mark.parametrize("n_points", [2, 11, 101, 257])
@pytest.mark.parametrize("alpha, angle_deg", [(5.0, 90.0), (10.0, 135.0), (2.0, -45.0)])
def test_inextensible_clamped_centreline(n_points, alpha, angle_deg):
    f = _force(alpha, angle_deg)
    pts = cantilever_shape(L_M, EI_NM2, f, n_points)
    assert pts.shape == (n_points, 2)
    seg = np.hypot(*np.diff(pts, axis=0).T)
    assert np.max(np.abs(seg - L_M / (n_points - 1))) < 1e-9 * L_M
    assert np.array_equal(pts[0], [0.0, 0.0])
    if n_points > 2:
        # first segment leaves along +x: its angle is about theta(ds/2) = kappa0 ds / 2, with
        # the base curvature from moment equilibrium kappa0 = (x_tip fy - y_tip fx) / EI
        kappa0 = (pts[-1, 0] * f[1] - pts[-1, 1] * f[0]) / EI_NM2
        ds = L_M / (n_points - 1)
        phi1 = math.atan2(pts[1, 1], pts[1, 0])
        assert abs(phi1) <= 0.55 * abs(kappa0) * ds + 1e-12
    else:
        assert np.allclose(np.hypot(*pts[-1]), L_M)


def test_centreline_follows_exact_curve():
    alpha, angle = 5.0, 120.0
    a = math.radians(angle)
    ref = shooting_sweep(angle, [alpha])[alpha]
    sol = _integrate(ref[2], alpha * math.cos(a), alpha * math.sin(a), dense=True)
    pts = cantilever_shape(1.0, 1.0, [alpha * math.cos(a), alpha * math.sin(a)], 101)
    exact = sol.sol(np.linspace(0, 1, 101))[2:].T
    # equilateral polyline vs the curve: deviation bounded by ~kappa^2 ds^2 L / 24
    assert np.max(np.hypot(*(pts - exact).T)) < 2e-5


def test_zero_force_is_straight():
    pts = cantilever_shape(0.05, 1e-3, [0.0, 0.0], 6)
    assert np.allclose(pts, np.column_stack([np.linspace(0, 0.05, 6), np.zeros(6)]))


def test_deterministic():
    f = _force(7.0, 140.0)
    assert np.array_equal(cantilever_shape(L_M, EI_NM2, f), cantilever_shape(L_M, EI_NM2, f))


def test_scaling_with_length_and_stiffness():
    # the shape depends on F L^2 / EI only (lengths scale with L)
    a = cantilever_shape(1.0, 1.0, [0.3, 3.0], 21)
    b = cantilever_shape(0.02, 2e-4, np.array([0.3, 3.0]) * 2e-4 / 0.02 ** 2, 21)
    assert np.allclose(b / 0.02, a, atol=1e-10)


def test_stiffening():
    f = _force(4.0, 90.0)
    lin = cantilever_shape(L_M, EI_NM2, f, 101)
    assert np.array_equal(cantilever_shape(L_M, EI_NM2, f, 101, stiffening_m=0.0), lin)
    stiff = cantilever_shape(L_M, EI_NM2, f, 101, stiffening_m=0.2 * L_M)
    assert stiff[-1, 1] < lin[-1, 1]
    stiffer = cantilever_shape(L_M, EI_NM2, f, 101, stiffening_m=1.0 * L_M)
    assert stiffer[-1, 1] < stiff[-1, 1]
    # against shooting with M = EI k (1 + a |k|)  (dimensionless a/L = 0.2)
    x_ref, y_ref, _ = shooting_sweep(90.0, [4.0], stiffening=0.2)[4.0]
    assert np.hypot(*(stiff[-1] / L_M - [x_ref, y_ref])) < 1e-6
    x_ref, y_ref, _ = shooting_sweep(135.0, [5.0], stiffening=0.5)[5.0]
    tip = cantilever_shape(1.0, 1.0, _force(5.0, 135.0, 1.0, 1.0), 51, stiffening_m=0.5)[-1]
    assert np.hypot(*(tip - [x_ref, y_ref])) < 1e-6


@pytest.mark.parametrize("kwargs, name", [
    (dict(length_m=-0.01), "length_m"),
    (dict(length_m=0.0), "length_m"),
    (dict(length_m=float("nan")), "length_m"),
    (dict(ei_Nm2=0.0), "ei_Nm2"),
    (dict(ei_Nm2=-1.0), "ei_Nm2"),
    (dict(tip_force_N=[np.inf, 0.0]), "tip_force_N"),
    (dict(tip_force_N=[np.nan, 0.0]), "tip_force_N"),
    (dict(tip_force_N=[1.0, 2.0, 3.0]), "tip_force_N"),
    (dict(n_points=1), "n_points"),
    (dict(n_points=2.5), "n_points"),
    (dict(stiffening_m=-0.1), "stiffening_m"),
])
def test_shape_bad_inputs(kwargs, name):
    args = dict(length_m=L_M, ei_Nm2=EI_NM2, tip_force_N=[0.0, 0.01], n_points=11)
    args.update(kwargs)
    with pytest.raises(ValueError, match=name):
        cantilever_shape(args.pop("length_m"), args.pop("ei_Nm2"), args.pop("tip_force_N"),
                         args.pop("n_points"), **args)


# --------------------------------------------------------------------------------------------
# contact solver
# --------------------------------------------------------------------------------------------
def _run(solver, stages, state=None):
    state = solver.initial_state() if state is None else state
    results = []
    for p in stages:
        res = solver.step(p, state)
        state = res.state
        results.append(res)
    return results


def _load_unload(p_max, n_up):
    up = np.linspace(0.0, p_max, n_up)
    return np.concatenate([up, up[::-1][1:]])


def _upward_face(mu):
    return ContactFace(normal=(0.0, 1.0), origin_m=(L_M, 0.0), direction=(0.0, 1.0), mu=mu)


def _tilted_face(mu=0.3):
    n = np.array([-0.5, 0.866]) / np.hypot(-0.5, 0.866)
    return ContactFace(normal=tuple(n), origin_m=(L_M, 0.0), direction=tuple(n), mu=mu)


def _cone_ok(face, results, rtol=1e-9):
    n, t = face.unit_normal, face.unit_tangent
    for r in results:
        ln, lt = float(r.force_on_tip_N @ n), float(r.force_on_tip_N @ t)
        scale = 1e-9 + abs(ln)
        assert ln >= -rtol * scale
        assert abs(lt) <= face.mu * ln + rtol * scale, (r.state, ln, lt)


def test_upward_face_pushes_rod_up_monotonically():
    face = _upward_face(0.3)
    solver = RodContactSolver(L_M, EI_NM2, face)
    stages = np.linspace(0.0, 0.02, 60)
    res = _run(solver, stages)
    assert res[0].state.mode == "free" and np.array_equal(res[0].force_on_tip_N, [0.0, 0.0])
    fy = np.array([r.force_on_tip_N[1] for r in res])
    assert np.all(np.diff(fy) > 0.0)
    for p, r in zip(stages[1:], res[1:]):
        assert r.state.mode in ("stick", "slip")
        assert abs(r.gap_m) < 1e-12 * L_M
        assert r.tip_m[1] == pytest.approx(p, abs=1e-12 * L_M)
        assert np.array_equal(r.centreline_m[-1], r.tip_m)
        assert r.centreline_m.shape == (101, 2)
    _cone_ok(face, res)


def test_small_deflection_force_matches_linear_stiffness():
    # frictionless, tiny push: fy = 3 EI delta / L^3
    solver = RodContactSolver(L_M, EI_NM2, _upward_face(0.0), n_segments=400)
    r = _run(solver, [1e-6])[0]
    assert r.force_on_tip_N[1] == pytest.approx(3 * EI_NM2 * 1e-6 / L_M ** 3, rel=1e-4)
    assert abs(r.force_on_tip_N[0]) < 1e-6 * r.force_on_tip_N[1]


@pytest.mark.parametrize("face_fn", [_upward_face, _tilted_face])
def test_contact_equilibrium_matches_exact_elastica(face_fn):
    """The rod in contact is an elastica under its tip force: check with shooting."""
    face = face_fn(0.3)
    for n_segments, tol in ((100, 1e-4), (400, 1e-5)):
        solver = RodContactSolver(L_M, EI_NM2, face, n_segments=n_segments)
        r = _run(solver, np.linspace(0.0, 0.012, 40))[-1]
        f = r.force_on_tip_N * L_M ** 2 / EI_NM2
        alpha, ang = float(np.hypot(*f)), math.degrees(math.atan2(f[1], f[0]))
        x_ref, y_ref, _ = shooting_sweep(ang, [alpha])[alpha]
        assert np.hypot(*(r.tip_m / L_M - [x_ref, y_ref])) < tol
        shape = cantilever_shape(L_M, EI_NM2, r.force_on_tip_N, 101)
        if n_segments == 100:
            assert np.max(np.hypot(*(shape - r.centreline_m).T)) < tol * L_M


def test_stick_keeps_tip_at_anchor():
    face = ContactFace(normal=(0.0, 1.0), origin_m=(L_M, 0.0), direction=(-0.2, 1.0), mu=0.6)
    solver = RodContactSolver(L_M, EI_NM2, face)
    stages = _load_unload(0.015, 150)
    res = _run(solver, stages)
    t = face.unit_tangent
    n_stick = 0
    for p, r in zip(stages, res):
        if r.state.mode == "stick":
            n_stick += 1
            pin = face.point_m(p) + r.state.anchor_m * t
            assert np.hypot(*(r.tip_m - pin)) < 1e-12 * L_M
            assert abs(r.gap_m) < 1e-12 * L_M
    assert n_stick >= 5
    # in stick the anchor is carried over unchanged
    for prev, r in zip(res[:-1], res[1:]):
        if r.state.mode == "stick" and prev.state.mode != "free":
            assert r.state.anchor_m == prev.state.anchor_m
    _cone_ok(face, res)


def test_slip_for_small_mu_on_cone_boundary():
    face = ContactFace(normal=(0.0, 1.0), origin_m=(L_M, 0.0), direction=(-0.2, 1.0), mu=0.05)
    res = _run(RodContactSolver(L_M, EI_NM2, face), _load_unload(0.015, 150))
    slips = [r for r in res if r.state.mode == "slip"]
    assert len(slips) > 0.9 * (len(res) - 2)
    n, t = face.unit_normal, face.unit_tangent
    for r in slips:
        ln, lt = r.force_on_tip_N @ n, r.force_on_tip_N @ t
        assert ln > 0.0
        assert abs(lt) == pytest.approx(face.mu * ln, rel=1e-12)
    _cone_ok(face, res)


def test_friction_cone_typical_sequence():
    face = _tilted_face(0.3)
    res = _run(RodContactSolver(L_M, EI_NM2, face), np.linspace(0.0, 0.030, 2000))
    _cone_ok(face, res)
    modes = {r.state.mode for r in res}
    assert modes == {"free", "stick", "slip"}
    assert all(abs(r.gap_m) < 1e-12 * L_M for r in res[1:])


def test_hysteresis_with_friction():
    stages = _load_unload(0.02, 100)
    res = _run(RodContactSolver(L_M, EI_NM2, _upward_face(0.3)), stages)
    fy = np.array([r.force_on_tip_N[1] for r in res])
    loading, unloading = fy[:100], fy[99:][::-1]
    gap = loading - unloading
    assert np.max(gap) > 0.1 * np.max(fy)
    assert np.all(gap[1:-1] > 0.0)  # loading branch above the unloading branch
    _cone_ok(_upward_face(0.3), res)


def test_no_hysteresis_without_friction():
    stages = _load_unload(0.02, 100)
    res = _run(RodContactSolver(L_M, EI_NM2, _upward_face(0.0)), stages)
    f = np.array([r.force_on_tip_N for r in res])
    assert np.max(np.abs(f[:100] - f[99:][::-1])) < 1e-9 * np.max(np.abs(f))
    assert np.max(np.abs(f[:, 0])) < 1e-12 * np.max(np.abs(f))  # frictionless: along n


def test_determinism_fresh_solvers_bit_identical():
    face = _tilted_face(0.3)
    stages = _load_unload(0.02, 150)
    a = _run(RodContactSolver(L_M, EI_NM2, face), stages)
    b = _run(RodContactSolver(L_M, EI_NM2, face), stages)
    assert len(stages) == 299
    assert np.array_equal([r.force_on_tip_N for r in a], [r.force_on_tip_N for r in b])
    assert np.array_equal([r.centreline_m for r in a], [r.centreline_m for r in b])
    assert [r.state for r in a] == [r.state for r in b]


def test_result_depends_only_on_stage_and_state():
    face = _tilted_face(0.3)
    stages = np.linspace(0.0, 0.030, 2000)
    res = _run(RodContactSolver(L_M, EI_NM2, face), stages)
    for k in (1, 2, 50, 700, 1800, 1900, 1990):
        fresh = RodContactSolver(L_M, EI_NM2, face)
        r = fresh.step(stages[k], res[k - 1].state)
        assert r.state.mode == res[k].state.mode
        assert r.state.anchor_m == pytest.approx(res[k].state.anchor_m, rel=1e-12, abs=1e-15)
        scale = np.max(np.abs(res[k].force_on_tip_N))
        assert np.max(np.abs(r.force_on_tip_N - res[k].force_on_tip_N)) <= 1e-12 * scale


def test_separation_returns_to_free():
    face = _tilted_face(0.3)
    solver = RodContactSolver(L_M, EI_NM2, face, n_points=21)
    stages = np.concatenate([np.linspace(0, 0.01, 30), np.linspace(0.01, -0.005, 40)])
    res = _run(solver, stages)
    last = res[-1]
    assert last.state == ContactState("free", 0.0)
    assert np.array_equal(last.force_on_tip_N, [0.0, 0.0])
    assert last.gap_m > 0.0
    assert np.allclose(last.centreline_m, np.column_stack([np.linspace(0, L_M, 21), np.zeros(21)]))
    # and contact can be made again afterwards
    again = solver.step(0.005, last.state)
    assert again.state.mode in ("stick", "slip") and again.force_on_tip_N @ face.unit_normal > 0


@pytest.mark.parametrize("n_points, n_segments", [(101, None), (51, 50), (21, 20)])
def test_contact_centreline_inextensible(n_points, n_segments):
    # exact spacing when n_segments == n_points - 1 (the default for n_points = 101)
    solver = RodContactSolver(L_M, EI_NM2, _tilted_face(0.3), n_points=n_points,
                              n_segments=n_segments)
    assert solver.n_segments == n_points - 1
    r = _run(solver, np.linspace(0, 0.02, 50))[-1]
    seg = np.hypot(*np.diff(r.centreline_m, axis=0).T)
    assert r.centreline_m.shape == (n_points, 2)
    assert np.max(np.abs(seg - L_M / (n_points - 1))) < 1e-9 * L_M
    assert np.array_equal(r.centreline_m[0], [0.0, 0.0])


def test_contact_with_stiffening_is_stiffer():
    stages = np.linspace(0, 0.015, 30)
    f0 = _run(RodContactSolver(L_M, EI_NM2, _upward_face(0.0)), stages)[-1].force_on_tip_N
    f1 = _run(RodContactSolver(L_M, EI_NM2, _upward_face(0.0), stiffening_m=0.01),
              stages)[-1].force_on_tip_N
    assert f1[1] > f0[1] > 0.0


def test_state_json_round_trip_and_result_fields():
    solver = RodContactSolver(L_M, EI_NM2, _tilted_face())
    r = _run(solver, [0.0, 0.002])[-1]
    assert isinstance(r, ContactResult)
    s = json.loads(json.dumps(r.state.to_dict()))
    assert ContactState.from_dict(s) == r.state
    assert json.loads(json.dumps(dataclasses.asdict(r.state))) == r.state.to_dict()
    assert r.force_on_tip_N.shape == (2,) and r.tip_m.shape == (2,)
    assert isinstance(r.gap_m, float)


def test_non_convergence_raises_runtime_error_naming_stage(monkeypatch):
    solver = RodContactSolver(L_M, EI_NM2, _tilted_face())
    state = solver.step(0.001, solver.initial_state()).state
    monkeypatch.setattr(solver, "_solve_slip", lambda *a, **k: None)
    monkeypatch.setattr(solver, "_solve_stick", lambda *a, **k: None)
    with pytest.raises(RuntimeError, match="stage_m=0.002"):
        solver.step(0.002, state)
    monkeypatch.undo()
    # the solver stays usable after a failure
    assert solver.step(0.002, state).state.mode in ("stick", "slip")


def test_contact_bad_inputs():
    face = _upward_face(0.3)
    with pytest.raises(ValueError, match="length_m"):
        RodContactSolver(-0.01, EI_NM2, face)
    with pytest.raises(ValueError, match="ei_Nm2"):
        RodContactSolver(L_M, 0.0, face)
    with pytest.raises(ValueError, match="n_points"):
        RodContactSolver(L_M, EI_NM2, face, n_points=1)
    with pytest.raises(ValueError, match="n_segments"):
        RodContactSolver(L_M, EI_NM2, face, n_points=101, n_segments=150)
    with pytest.raises(ValueError, match="face"):
        RodContactSolver(L_M, EI_NM2, "face")
    with pytest.raises(ValueError, match="direction"):
        RodContactSolver(L_M, EI_NM2, ContactFace((0.0, 1.0), (L_M, 0.0), (1.0, 0.0)))
    with pytest.raises(ValueError, match="direction"):
        ContactFace((0.0, 1.0), (L_M, 0.0), (0.0, -1.0))
    with pytest.raises(ValueError, match="mu"):
        ContactFace((0.0, 1.0), (L_M, 0.0), (0.0, 1.0), mu=-0.1)
    with pytest.raises(ValueError, match="normal"):
        ContactFace((0.0, 0.0), (L_M, 0.0), (0.0, 1.0))
    with pytest.raises(ValueError, match="origin_m"):
        ContactFace((0.0, 1.0), (np.nan, 0.0), (0.0, 1.0))
    with pytest.raises(ValueError, match="mode"):
        ContactState("sliding", 0.0)
    solver = RodContactSolver(L_M, EI_NM2, face)
    with pytest.raises(ValueError, match="stage_m"):
        solver.step(float("nan"), solver.initial_state())
    with pytest.raises(ValueError, match="state"):
        solver.step(0.0, "free")
