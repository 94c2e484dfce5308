"""Hybrid position–force control (thesis future work 3): steer the tip to a target contact point,
then regulate the contact force — as one :class:`~cflab.control.controllers.ForceController`, so
the loop's safety layer (ceiling, look-ahead, lost vision/link) guards every phase.

Phases of :class:`HybridController`:

1. ``position`` — the handle-roll and knob servos are sent to the target's roll ``φ*`` and knob
   ``k*`` (inverse kinematics of the pre-bent distal shaft, :class:`PrebentKinematics`: the
   unloaded distal shaft is a circular arc whose tip turns by ``knob_tip_angle_per_rad · k``),
   the insertion motor holds (duty 0). The tip position is measured as the EM sensor's pose
   (roll, at the junction) composed with the arc's tip for the knob servo's present position and
   the insertion reconstructed from the commands (:class:`~cflab.control.identification.MotorSpec`).
2. ``tare`` — once roll and knob are within tolerance, the estimate is averaged over
   ``tare_ticks`` ticks in free space and subtracted from then on (the estimator sees a
   pre-bent shaft as a loaded one — notebook 07's knob sweep — so its free-space reading is
   its bias at this pose, as one tares a force sensor; the safety layer keeps the raw estimate).
3. ``approach`` — insert toward the target's insertion
   (a P law on the reconstructed insertion, ``approach_gain_pwm_per_m``, at most
   ``approach_pwm``), creeping at ``creep_pwm`` over the last ``position_tol_m`` and beyond,
   until the estimate exceeds ``contact_N`` (the target point is on the surface).
4. ``force`` — the inner force controller (``pd``, ``pd_ff``, ``repetitive``) regulates the
   reference from here; its state starts at the switch.

Servos are ``position_rad`` / ``set_goal_rad`` objects (:class:`cflab.hardware.dynamixel`
servos on the bench); the EM tracker has ``read() -> EMReading``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from cflab.control.controllers import ForceController
from cflab.control.identification import MotorSpec
from cflab.control.references import Reference

__all__ = ["PrebentKinematics", "HybridConfig", "HybridController", "KnobAwareEstimator",
           "roll_of_pose"]


@dataclass(frozen=True)
class PrebentKinematics:
    """Unloaded pre-bent distal shaft: length and tip angle per knob radian (rig data)."""

    length_m: float
    knob_tip_angle_per_rad: float = 1.0

    def kappa0_per_m(self, knob_rad: float) -> float:
        """Natural curvature (1/m) of the distal shaft at this knob angle (a uniform arc)."""
        return self.knob_tip_angle_per_rad * float(knob_rad) / self.length_m

    def tip_in_plane_m(self, knob_rad: float, insertion_m: float = 0.0) -> np.ndarray:
        """Tip of the unloaded arc in the bending plane (shaft axis x, lateral y), m."""
        th = self.knob_tip_angle_per_rad * float(knob_rad)
        L = self.length_m
        if abs(th) < 1e-9:
            return np.array([L + insertion_m, 0.0])
        return np.array([L * math.sin(th) / th + insertion_m, L * (1 - math.cos(th)) / th])

    def tip_in_world_m(self, roll_rad: float, knob_rad: float, insertion_m: float) -> np.ndarray:
        x, y = self.tip_in_plane_m(knob_rad, insertion_m)
        return np.array([x, y * math.cos(roll_rad), y * math.sin(roll_rad)])

    def inverse(self, target_m) -> tuple[float, float, float]:
        """``(roll, knob, insertion)`` that put the unloaded tip at ``target_m`` (world, m)."""
        p = np.asarray(target_m, float)
        lateral = math.hypot(p[1], p[2])
        roll = math.atan2(p[2], p[1]) if lateral > 1e-9 else 0.0
        L = self.length_m
        if lateral > 0.7 * L:
            raise ValueError(f"target {p} is {lateral:.4f} m off the shaft axis; the distal "
                             f"shaft ({L} m) reaches at most {0.7 * L:.4f} m")
        th = 0.0 if lateral < 1e-9 else brentq(
            lambda t: L * (1 - math.cos(t)) / t - lateral, 1e-9, 2.5)
        knob = th / self.knob_tip_angle_per_rad
        return roll, knob, float(p[0] - self.tip_in_plane_m(knob)[0])


def roll_of_pose(pose) -> float:
    """Roll about the shaft axis (world x) of an EM pose's rotation."""
    R = np.asarray(pose.rotation)
    return math.atan2(R[2, 1], R[1, 1])


@dataclass(frozen=True)
class HybridConfig:
    """Switching settings: servo tolerances, approach duty, contact threshold (N)."""

    roll_tol_rad: float = 0.005
    knob_tol_rad: float = 0.005
    approach_pwm: float = 60.0
    approach_gain_pwm_per_m: float = 2e4
    creep_pwm: float = 30.0
    contact_N: float = 0.015
    position_tol_m: float = 1e-3
    tare_ticks: int = 10


class HybridController(ForceController):
    """Position phase → approach → force regulation (module notes)."""

    name = "hybrid"

    def __init__(self, inner: ForceController, kinematics: PrebentKinematics, target_m,
                 roll_servo, knob_servo, em, motor: MotorSpec, clock,
                 config: HybridConfig | None = None, observer=None) -> None:
        self.observer = observer  # optional callable(t_s, phase): e.g. the twin's truth logger
        self.inner = inner
        self.pd = getattr(inner, "pd", None)
        self.period_s = inner.period_s
        self.kin = kinematics
        self.target_m = np.asarray(target_m, float)
        self.roll_servo, self.knob_servo, self.em = roll_servo, knob_servo, em
        self.motor, self.clock = motor, clock
        self.config = config or HybridConfig()
        self.roll_goal, self.knob_goal, self.insertion_goal = kinematics.inverse(self.target_m)

    def start(self, reference: Reference | None) -> None:
        self._ref = reference
        self.phase = "position"
        self.log: list[dict] = []
        self.t_contact_s: float | None = None
        self.t_within_s: float | None = None
        self._tare: list[float] = []
        self.tare_N = 0.0
        self._x_m, self._v, self._last_t, self._last_duty = 0.0, 0.0, None, 0.0
        self.roll_servo.set_goal_rad(self.roll_goal)
        self.knob_servo.set_goal_rad(self.knob_goal)

    def _integrate(self, t_s: float) -> None:
        """Insertion reconstructed from the commands (speed map, lag)."""
        if self._last_t is not None:
            dt = t_s - self._last_t
            m = self.motor
            a = 1 - math.exp(-dt / m.time_constant_s) if m.time_constant_s > 0 else 1.0
            v_new = self._v + (m.speed(self._last_duty) - self._v) * a
            self._x_m += 0.5 * (self._v + v_new) * dt
            self._v = v_new
        self._last_t = t_s

    def measured_tip_m(self) -> np.ndarray:
        reading = self.em.read()
        roll = roll_of_pose(reading.pose)
        return self.kin.tip_in_world_m(roll, self.knob_servo.position_rad, self._x_m)

    def step(self, t_s: float, f_desired_N: float, f_estimated_N: float) -> float:
        if not (math.isfinite(f_desired_N) and math.isfinite(f_estimated_N)):
            raise ValueError(f"hybrid step needs finite forces, got desired={f_desired_N!r}, "
                             f"estimated={f_estimated_N!r}")
        c = self.config
        self._integrate(t_s)
        tip = self.measured_tip_m()
        err = float(np.linalg.norm(tip - self.target_m))
        if self.t_within_s is None and err <= c.position_tol_m:
            self.t_within_s = t_s
        if self.phase == "position":
            roll = roll_of_pose(self.em.read().pose)
            if (abs(roll - self.roll_goal) <= c.roll_tol_rad
                    and abs(self.knob_servo.position_rad - self.knob_goal) <= c.knob_tol_rad):
                self.phase = "tare" if c.tare_ticks > 0 else "approach"
        elif self.phase == "tare":
            self._tare.append(f_estimated_N)
            if len(self._tare) >= c.tare_ticks:
                self.tare_N = float(np.mean(self._tare))
                self.phase = "approach"
        f_estimated_N = f_estimated_N - self.tare_N
        if self.phase == "approach" and f_estimated_N >= c.contact_N:
            self.phase = "force"
            self.t_contact_s = t_s
            self.inner.start(_shifted(self._ref, t_s))
            self._t_switch = t_s
        if self.phase in ("position", "tare"):
            u = 0.0
        elif self.phase == "approach":
            u = min(c.approach_pwm, max(c.creep_pwm, c.approach_gain_pwm_per_m
                                        * (self.insertion_goal - self._x_m)))
        else:
            self.inner.estimate_age_s = self.estimate_age_s  # the loop sets it on this one
            u = self.inner.step(t_s - self._t_switch, f_desired_N, f_estimated_N)
        self.log.append({"t_s": t_s, "phase": self.phase, "tip_error_m": err,
                         "insertion_est_m": self._x_m, "f_tared_N": f_estimated_N})
        self._last_duty = u
        if self.observer is not None:
            self.observer(t_s, self.phase)
        return u

    def describe(self) -> dict:
        return {"name": self.name, "inner": self.inner.describe(),
                "target_m": self.target_m.tolist(), "roll_goal_rad": self.roll_goal,
                "knob_goal_rad": self.knob_goal, "config": self.config.__dict__}


class KnobAwareEstimator:
    """A loop estimator for a knob-deflected shaft: an inverse-elastica zoo estimator
    (:class:`cflab.models.zoo.methods.ElasticaEstimator`) whose natural curvature is the
    knob's at the frame's exposure (:meth:`PrebentKinematics.kappa0_per_m`).

    A straight-shaft estimator (the thesis's, trained with the knob neutral) reads a pre-bent
    shaft as a loaded one; a tare removes that offset but not the changed stiffness of the
    bent shape (issue 17's hybrid run: 0.18 N true at a tared 0.2 N). The elastica with the
    knob's ``κ0`` models the pre-bend itself. Its inputs are rig data: the shaft's length and
    EI (the estimator's geometry) and the knob's tip angle per radian (a free-space knob
    sweep, notebook 07) — on the twin these are the numbers the twin is built from, so its
    accuracy there holds partly by construction.

    The frame is older than the servo's present position: each call records ``(clock,
    knob position)`` and uses the knob interpolated at ``now − (latency_s +
    camera.last_frame_age_s)`` (the loop's frame age). Measured without it: a present-position
    ``κ0`` against a lagging frame reads 3 N at 0.05 rad into a 0.15 rad turn, and a fixed
    goal ``κ0`` on the still straight shaft reads 3 N too (a pre-curved rod is straightened
    by tension: the straight image is explained by a large axial pull). Both trip the ceiling.

    ``predict(image) -> (fx_N, fy_N)``; refusals are the zoo estimator's (no catheter, frame
    size). The inverse solver (its start table) is rebuilt when ``κ0 L`` moves by more than
    ``kappa0_tol`` (rad of tip angle; a Dynamixel tick is 1.5 mrad).
    """

    def __init__(self, elastica, kinematics: PrebentKinematics, knob_servo, clock, camera,
                 latency_s: float, *, kappa0_tol: float = 1e-3, history_s: float = 2.0) -> None:
        if getattr(elastica, "method", None) != "elastica":
            raise ValueError("KnobAwareEstimator needs an 'elastica' zoo estimator, got "
                             f"{type(elastica).__name__}")
        if not (math.isfinite(float(latency_s)) and latency_s >= 0):
            raise ValueError(f"latency_s must be finite and >= 0, got {latency_s!r}")
        self.elastica, self.kin, self.knob_servo = elastica, kinematics, knob_servo
        self.clock, self.camera, self.latency_s = clock, camera, float(latency_s)
        self.kappa0_tol, self.history_s = float(kappa0_tol), float(history_s)
        self._hist: list[tuple[float, float]] = []

    def knob_at_exposure_rad(self) -> float:
        t = float(self.clock.now_s())
        self._hist.append((t, float(self.knob_servo.position_rad)))
        while len(self._hist) > 2 and self._hist[1][0] < t - self.history_s:
            self._hist.pop(0)
        age = self.latency_s + float(getattr(self.camera, "last_frame_age_s", 0.0) or 0.0)
        ts, ks = zip(*self._hist)
        return float(np.interp(t - age, ts, ks))

    def predict(self, image) -> np.ndarray:
        k0 = self.kin.kappa0_per_m(self.knob_at_exposure_rad())
        if abs(k0 - float(self.elastica.params["kappa0_per_m"])) * self.kin.length_m \
                > self.kappa0_tol:
            self.elastica.set_params(kappa0_per_m=k0)
        return self.elastica.predict_one(image)


def _shifted(ref: Reference | None, t0_s: float) -> Reference | None:
    """The reference as seen from ``t0_s`` (the inner controller's clock starts at the switch)."""
    if ref is None:
        return None
    p = dict(ref.params)
    if ref.kind == "step":
        p["t_step_s"] = max(p.get("t_step_s", 0.0) - t0_s, 0.0)
    return Reference(ref.kind, max(ref.duration_s - t0_s, 1e-6), p)
