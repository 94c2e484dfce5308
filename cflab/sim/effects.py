"""The bench error sources of :class:`cflab.config.realism.RealismConfig` as twin physics.

The configuration (values and their sources) lives in :mod:`cflab.config.realism`; this module
holds the models the twin (:mod:`cflab.sim.twin`, :mod:`cflab.sim.twin_devices`) and the
renderer (:mod:`cflab.sim.render`) call when a source is on:

* :class:`ShaftCreep` — standard linear solid (one-term Prony series) on the tip-force history;
* :func:`clamp_offset_m` — the holder's translational compliance as a stage-travel offset;
* :func:`camera_gain` — auto-exposure drift times mains flicker integrated over the exposure;
  :func:`camera_optics` — the renderer's arguments of every camera source of one frame;
* :func:`mjpeg_roundtrip` — the C920's MJPEG stream (``cv2.imencode`` / ``cv2.imdecode``);
* :func:`frame_exposure_times_s` — when each image row was exposed (frame latency + rolling
  shutter), for the frame-to-force timing skew.

Randomness is keyed like the devices' (``default_rng([seed, STREAM_EFFECTS, k])``) and drawn
only when a source is on, so the ideal twin's streams are untouched.
"""

from __future__ import annotations

import math

import numpy as np

from cflab.config.realism import RealismConfig

__all__ = ["ShaftCreep", "clamp_offset_m", "camera_gain", "camera_optics", "mjpeg_roundtrip",
           "frame_exposure_times_s", "flicker_amplitude", "STREAM_EFFECTS"]

#: Random stream of the camera/timing effects (the devices use 1–4).
STREAM_EFFECTS = 5


class ShaftCreep:
    """Viscoelastic relaxation of the shaft: a standard linear solid on the force history.

    The relaxation function is ``R(t) = 1 − g + g·exp(−t/τ)`` (``R(0) = 1``: the instantaneous
    response is the elastic twin's). By Boltzmann superposition the force after elastic force
    increments ``ΔF_k`` at times ``t_k`` is ``Σ ΔF_k R(t − t_k)``, kept as one internal state
    (the relaxing part ``h``). Exact for a linear material whose deformation is proportional
    to the load; for the elastica under a tip load the elastic shape stays that of the
    instantaneous response (the face holds the tip), so only the force relaxes.

    Parameters
    ----------
    fraction : float
        Prony weight ``g`` (0 ≤ g < 1): the part of a held force that relaxes away.
    tau_s : float
        Relaxation time ``τ``.

    Examples
    --------
    >>> c = ShaftCreep(0.2, 2.0)
    >>> c.on_move(np.array([0.0, 1.0]), 0.0)
    >>> round(float(c.force_N(2.0)[1]), 4)  # 1 − 0.2 + 0.2·e⁻¹
    0.8736
    """

    def __init__(self, fraction: float, tau_s: float) -> None:
        self.g = float(fraction)
        self.tau_s = float(tau_s)
        self.reset()

    def reset(self) -> None:
        self.f_el = np.zeros(2)
        self.h = np.zeros(2)
        self.t_last_s = 0.0

    def on_move(self, f_elastic_N: np.ndarray, t_s: float) -> None:
        """A move ended at ``t_s`` with the new elastic (instantaneous) force ``f_elastic_N``."""
        f = np.asarray(f_elastic_N, float)
        self.h = self.h * math.exp(-(t_s - self.t_last_s) / self.tau_s) + self.g * (f - self.f_el)
        self.f_el = f.copy()
        self.t_last_s = float(t_s)

    def force_N(self, t_s: float) -> np.ndarray:
        """The relaxed force at time ``t_s`` (≥ the last move)."""
        dt = max(float(t_s) - self.t_last_s, 0.0)
        return (1.0 - self.g) * self.f_el + self.h * math.exp(-dt / self.tau_s)


def clamp_offset_m(force_on_tip_N: np.ndarray, stiffness_N_per_m: float,
                   normal: np.ndarray, direction: np.ndarray) -> tuple[float, np.ndarray]:
    """Holder compliance: the base of the shaft moves by ``u = F / k`` along the tip load
    ``F``; the face relative to the base is then ``u`` closer, i.e. the stage travel the rod
    sees is shorter by ``(n·u)/(n·d)``. Returns ``(travel_offset_m, u_m)``. (The tangential
    part of ``u`` moves the image of the shaft but is not fed back into the friction anchor:
    it is below 0.1 mm at the stated stiffness.)"""
    u = np.asarray(force_on_tip_N, float) / float(stiffness_N_per_m)
    n, d = np.asarray(normal, float), np.asarray(direction, float)
    return float(n @ u) / float(n @ d), u


def flicker_amplitude(depth: float, mains_hz: float, exposure_s: float) -> float:
    """Relative amplitude of the frame brightness under light ``1 + m·sin(2π·2f·t)``
    integrated over an exposure ``T``: ``m·|sinc(2f·T)|`` (``sinc(x) = sin(πx)/(πx)``); zero
    when the exposure is a multiple of the flicker period."""
    return float(depth) * abs(float(np.sinc(2.0 * mains_hz * exposure_s)))


def camera_gain(cfg: RealismConfig, t_s: float, rng: np.random.Generator,
                ae_phase: float) -> float:
    """Exposure gain of one frame: auto-exposure drift at time ``t_s`` times mains flicker
    at a random phase (the camera runs unlocked to the mains)."""
    g = 1.0
    if cfg.exposure_drift:
        g *= 1.0 + cfg.exposure_drift_fraction * math.sin(
            2 * math.pi * t_s / cfg.exposure_drift_period_s + ae_phase)
    if cfg.flicker:
        a = flicker_amplitude(cfg.flicker_depth, cfg.mains_hz, cfg.exposure_s)
        g *= 1.0 + a * math.sin(rng.uniform(0.0, 2 * math.pi))
    return g


def camera_optics(cfg: RealismConfig, seed: int, frame_index: int, t_s: float) -> dict:
    """The renderer's keyword arguments for frame ``frame_index`` exposed at ``t_s``: exposure
    gain (auto-exposure drift, flicker), focus blur and shot noise of the sources that are on,
    and the frame's effects stream ``effects_rng`` (``default_rng([seed, STREAM_EFFECTS,
    frame_index])``; the auto-exposure phase is the seed's)."""
    erng = np.random.default_rng([seed, STREAM_EFFECTS, int(frame_index)])
    if cfg.exposure_drift or cfg.flicker:
        phase = np.random.default_rng([seed, STREAM_EFFECTS]).uniform(0, 2 * np.pi)
        gain = camera_gain(cfg, t_s, erng, phase)
    else:
        gain = 1.0
    return {"exposure_gain": gain, "blur_px": cfg.focus_blur_px if cfg.focus_blur else 0.0,
            "shot_noise_DN_per_e": cfg.shot_noise_DN_per_e if cfg.camera_shot_noise else 0.0,
            "effects_rng": erng}


def mjpeg_roundtrip(img: np.ndarray, quality: int) -> np.ndarray:
    """Encode a grey frame as JPEG at ``quality`` and decode it (the C920's MJPEG stream)."""
    import cv2

    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - OpenCV always encodes a uint8 grey image
        raise RuntimeError("cv2.imencode failed to JPEG-encode the frame")
    return cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)


def frame_exposure_times_s(cfg: RealismConfig, t_grab_s: float, n_rows: int,
                           rng: np.random.Generator) -> np.ndarray:
    """Exposure time of every image row: the frame was exposed a latency ``U(0, max)`` before
    the grab (``timing_skew``), row ``r`` a further ``r·line_time_s`` later with a rolling
    shutter (the last row at the grab for a zero latency)."""
    rows = np.arange(n_rows, dtype=float)
    readout = (rows - (n_rows - 1)) * cfg.line_time_s if cfg.rolling_shutter else 0.0 * rows
    latency = rng.uniform(0.0, cfg.frame_latency_max_s) if cfg.timing_skew else 0.0
    return t_grab_s - latency + readout
