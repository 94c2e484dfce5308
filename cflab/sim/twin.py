"""The uni-planar rig's digital twin: mechanics + camera + sensor + stage behind :class:`Rig`.

Geometry (bending plane, metres): the deflectable shaft is clamped at (0, 0) with tangent +x.
The force sensor's face is a straight line below the unloaded tip, tilted by
``contact.face_angle_deg``; the stage pushes it along its normal. At stage position 0 the face
is ``contact.gap_m`` from the unloaded tip (0: first contact at the first sample). The force
on the tip follows from the quasi-static equilibrium of the elastica with its tip on the face
(unilateral contact, Coulomb friction), solved by :class:`cflab.sim.catheter.RodContactSolver`.
"""

from __future__ import annotations

import logging

import numpy as np

from cflab.config import RigConfig
from cflab.devices import ResumePoint, Rig
from cflab.sim.mechanics import ContactFace, ContactState, RodContactSolver
from cflab.sim.render import RigRenderer, SceneConfig
from cflab.sim.twin_devices import SimClock, TwinCamera, TwinForceSensor, TwinStage

__all__ = ["UniplanarTwin", "open_twin_rig", "scene_config"]

log = logging.getLogger(__name__)

#: Sensor axes relative to the bending plane: rotated 180° about z, so that the force the tip
#: applies to the sensor reads as the force on the tip in bending-plane axes.
_SENSOR_ROT = np.diag([-1.0, -1.0, 1.0])


def scene_config(cfg: RigConfig) -> SceneConfig:
    """The renderer's :class:`SceneConfig` from a rig configuration."""
    return SceneConfig(camera=cfg.camera.intrinsics, distance_m=cfg.camera.distance_m,
                       base_px=tuple(cfg.camera.base_px), noise_std=cfg.camera.noise_std,
                       shaft_diameter_m=cfg.catheter.diameter_m)


class UniplanarTwin:
    """Physical state of the twin rig and its ground truth.

    Parameters
    ----------
    config : RigConfig
    seed : int
        Seeds the static scene texture, the sensor's offsets/drift and all noise.
    """

    def __init__(self, config: RigConfig, seed: int = 0) -> None:
        self.config = config
        self.seed = int(seed)
        cat, con = config.catheter, config.contact
        a = np.deg2rad(con.face_angle_deg)
        normal = np.array([-np.sin(a), np.cos(a)])
        # The mechanics constrain the centreline's end to this line; the sensor's physical face
        # lies one shaft radius further along -normal, where the rounded tip touches it.
        origin = np.array([cat.length_m, 0.0]) - con.gap_m * normal
        self.face = ContactFace(normal=tuple(normal), origin_m=tuple(origin),
                                direction=tuple(normal), mu=con.mu)
        self.solver = RodContactSolver(cat.length_m, cat.ei_Nm2, self.face,
                                       stiffening_m=cat.stiffening_m)
        self.renderer = RigRenderer(scene_config(config), seed=self.seed)
        self.clock = SimClock()
        self.stage = TwinStage(config.stage, self.clock, on_move=self._on_move)
        self.sensor = TwinForceSensor(config.sensor, self.clock, self.sensor_wrench, self.seed)
        w, h = config.camera.intrinsics.image_size
        self.camera = TwinCamera(self.render, (w, h), self.seed, self.clock)
        self.state: ContactState = self.solver.initial_state()
        self.result = self.solver.step(0.0, self.state)
        self.state = self.result.state

    # ------------------------------------------------------------------ physics
    def _on_move(self, steps: int) -> None:
        self.result = self.solver.step(steps * self.stage.step_m, self.state)
        self.state = self.result.state

    @property
    def stage_m(self) -> float:
        return self.stage.position_m

    @property
    def tip_force_N(self) -> np.ndarray:
        """True force the face exerts on the tip, (2,) N, bending-plane axes."""
        return np.asarray(self.result.force_on_tip_N, dtype=float)

    @property
    def centreline_m(self) -> np.ndarray:
        """True shaft centreline (n, 2) in metres."""
        return self.result.centreline_m

    def centreline_px(self) -> np.ndarray:
        """True shaft centreline projected into the (distorted) image, (n, 2) px."""
        return self.renderer.project_centreline_px(self.centreline_m)

    def sensor_wrench(self) -> np.ndarray:
        """True wrench on the sensor in its own axes: [Fx, Fy, Fz, Tx, Ty, Tz]."""
        f_on_sensor = np.array([*(-self.tip_force_N), 0.0])
        r = np.array([*(self.result.tip_m - self.face_centre_m()), 0.0])
        torque = np.cross(r, f_on_sensor)
        return np.concatenate([_SENSOR_ROT @ f_on_sensor, _SENSOR_ROT @ torque])

    def face_centre_m(self) -> np.ndarray:
        """Centre of the sensor's physical face (moves with the stage), in metres."""
        return (np.asarray(self.face.point_m(self.stage_m))
                - self.config.catheter.diameter_m / 2 * np.asarray(self.face.unit_normal)
                + self.config.contact.face_centre_offset_m * np.asarray(self.face.unit_tangent))

    def render(self, rng: np.random.Generator, extras=None) -> np.ndarray:
        """Render the current state as a camera frame."""
        return self.renderer.render(self.centreline_m, self.face_centre_m(),
                                    np.asarray(self.face.unit_normal), rng, extras)

    def ground_truth(self) -> dict:
        """True force and contact mode of the current state (recorded by the acquisition)."""
        f = self.tip_force_N
        return {"fx_true_N": float(f[0]), "fy_true_N": float(f[1]), "contact": self.state.mode}

    # ------------------------------------------------------------------ resuming
    def resume(self, point: ResumePoint) -> None:
        """Continue from a stored acquisition: replay the mechanics through the stored stage
        positions (so contact states and solver warm starts are those of the original run),
        and restore the clock and the frame/read counters that key the noise."""
        self.solver = RodContactSolver(self.config.catheter.length_m, self.config.catheter.ei_Nm2,
                                       self.face, stiffening_m=self.config.catheter.stiffening_m)
        self.state = self.solver.initial_state()
        self.result = self.solver.step(0.0, self.state)
        self.state = self.result.state
        for steps in point.stage_steps:
            self.stage.set_position_steps(steps)
            self._on_move(steps)
        self.clock.t_s = float(point.t_s)
        self.camera.frames = point.samples_done
        self.sensor.reads = point.samples_done


def open_twin_rig(config: RigConfig | None = None, seed: int = 0) -> Rig:
    """Open the twin as a :class:`Rig` (camera, sensor, stage, simulated clock)."""
    config = config or RigConfig()
    twin = UniplanarTwin(config, seed)
    return Rig(backend="twin", camera=twin.camera, sensor=twin.sensor, stage=twin.stage,
               clock=twin.clock, config=config, twin=twin)
