"""Force controllers behind one interface, selectable by name: ``pd``, ``pd_ff``, ``repetitive``.

Every controller is run by the same loop (:func:`cflab.control.loop.run_loop`): same safety
layer, same clamps (the controller's ``±output_limit_pwm`` and the loop's ``±255``), same
ceiling look-ahead and stop reasons. The interface (:class:`ForceController`) is

* ``period_s`` — the controller period;
* ``start(reference)`` — called once before the first tick (a controller may read the
  reference's future values: feed-forward and the period of a periodic reference);
* ``step(t_s, f_desired_N, f_estimated_N) -> float`` — the signed duty (PWM counts);
* ``estimate_age_s`` — set by the loop before each ``step``: the age of the frame the estimate
  comes from (the camera's latency plus how long the host held the frame), s;
* ``describe() -> dict`` — its settings, logged in ``ControlResult.config["controller"]``.

Controllers
-----------
``pd`` (:class:`PDController`)
    The thesis's PD law (:class:`cflab.control.pd.PDForceController`), unchanged.
``pd_ff`` (:class:`PDFeedForwardController`)
    PD plus the duty that makes the insertion follow the reference's rate through an identified
    plant model (:class:`PlantModel`: insertion per newton from the local contact stiffness, on
    loading and on unloading; the motor's speed map and dead band; its lag and the link delay
    as a look-ahead ``lead_s`` on the reference). The PD then acts on the error against the
    reference delayed by the estimate's age (``estimate_delay_s``, by default the age the loop
    measures for each frame: the frame the loop sees is that old), so it corrects the model's
    error instead of fighting the feed-forward.
``repetitive`` (:class:`RepetitiveController`)
    ``pd_ff`` following a learned correction of its reference (repetitive control by reference
    modification) for periodic references and for the heartbeat: one memory of one period per
    learned period (the reference's, and the disturbance's estimated online from the error
    spectrum), updated every period as ``L ← clip(Q * (L + γ e))`` on the latency-matched
    error, with a zero-phase binomial FIR low-pass ``Q`` (the learning filter: ``0 <= Q(ω) <= 1``
    at every frequency, so with ``0 < γ <= 1`` and a near-unity closed loop the recursion
    contracts) and ``|ΣL| <= max_correction_N`` (the bound on the learned command).

The direction-of-motion-aware estimate is :class:`cflab.control.direction.DirectionAwareEstimator`
(a loop option: it wraps any estimator).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from cflab._validation import NONNEG, POSITIVE, Flag, Integer, Optional, Real, Validated
from cflab.control.pd import PDConfig, PDForceController
from cflab.control.references import Reference

__all__ = ["ForceController", "PDController", "PlantModel", "FeedForwardConfig",
           "PDFeedForwardController", "RepetitiveConfig", "RepetitiveController",
           "CONTROLLERS", "make_controller", "as_controller", "reference_rate_N_per_s",
           "reference_period_s"]

#: Controller names accepted by :func:`make_controller` (and ``run_loop(controller=...)``).
CONTROLLERS = ("pd", "pd_ff", "repetitive")


class ForceController:
    """Interface of a force controller (see the module notes); subclasses implement ``step``."""

    name = "?"
    period_s: float
    estimate_age_s: float | None = None

    def start(self, reference: Reference | None) -> None:  # pragma: no cover - interface
        """Reset the state for a new run following ``reference``."""

    def step(self, t_s: float, f_desired_N: float, f_estimated_N: float) -> float:
        raise NotImplementedError

    def describe(self) -> dict:
        return {"name": self.name}


def _check_finite(f_desired_N: float, f_estimated_N: float) -> None:
    if not (math.isfinite(f_desired_N) and math.isfinite(f_estimated_N)):
        raise ValueError(f"controller step needs finite forces, got desired={f_desired_N!r}, "
                         f"estimated={f_estimated_N!r}")


class PDController(ForceController):
    """The thesis's PD (:class:`PDForceController`) behind the :class:`ForceController` interface.

    Examples
    --------
    >>> from cflab.control.controllers import PDController
    >>> from cflab.control import PDConfig
    >>> c = PDController(PDConfig(kp_pwm_per_N=1000.0, kd_pwm_s_per_N=0.0))
    >>> c.start(None); c.step(0.0, 0.2, 0.1)
    100.0
    """

    name = "pd"

    def __init__(self, pd: PDConfig | None = None) -> None:
        self.pd = pd or PDConfig()
        self.period_s = self.pd.period_s
        self._pd = PDForceController(self.pd)

    def start(self, reference: Reference | None) -> None:
        self._pd.reset()

    def step(self, t_s: float, f_desired_N: float, f_estimated_N: float) -> float:
        return self._pd.update(f_desired_N, f_estimated_N)

    def describe(self) -> dict:
        return {"name": self.name, "pd": asdict(self.pd)}


# ------------------------------------------------------------------------ reference helpers
def reference_rate_N_per_s(reference: Reference, t_s: float, dt_s: float = 1e-3) -> float:
    """The reference's rate at ``t_s`` (N/s): analytic for sines, zero between level steps."""
    if reference.kind == "sine":
        p = reference.params
        ramp = p.get("ramp_s", 0.0)
        if t_s < ramp:
            return 0.0
        w = 2 * math.pi * p["frequency_hz"]
        return 0.5 * p["peak_to_peak_N"] * w * math.cos(w * (t_s - ramp))
    # steps and levels: piecewise constant (the PD handles the jumps)
    return 0.0


def reference_period_s(reference: Reference | None) -> float | None:
    """Period of a periodic reference (the sine's), else None."""
    if reference is not None and reference.kind == "sine":
        return 1.0 / float(reference.params["frequency_hz"])
    return None


# ------------------------------------------------------------------------ plant model
@dataclass
class PlantModel:
    """Identified insertion plant: contact curve on loading and unloading, motor speed map.

    Attributes
    ----------
    load_coef, unload_coef : list of float
        ``np.polyval`` coefficients of the insertion rate per force, ``dx/dF`` (m/N) as a
        polynomial in ``F`` (N), fitted on a loading and an unloading sweep (the tip friction
        reverses on unloading, so the contact is stiffer there).
    f_range_N : (float, float)
        Force range the fit covers (outside it ``dx/dF`` is held at the end values).
    max_speed_m_per_s : float
        Insertion speed at full duty (datasheet: no-load RPM × lead).
    dead_band_pwm : float
        Duty below which the motor does not move.
    lag_s : float
        Motor time constant plus command latency (the feed-forward looks this far ahead).
    source : str
        How the model was obtained (``identified on <backend>``).
    fit_rms_m : dict
        Residual of the contact-curve fit per branch, m.
    dead_band_blend_m_per_s : float
        Below this speed the dead-band compensation is scaled down linearly (5 mm/s, about 4 %
        of full speed).
    """

    load_coef: list
    unload_coef: list
    f_range_N: tuple
    max_speed_m_per_s: float
    dead_band_pwm: float
    lag_s: float
    source: str = ""
    fit_rms_m: dict = field(default_factory=dict)
    dead_band_blend_m_per_s: float = 0.005

    def dx_dF_m_per_N(self, force_N: float, loading: bool) -> float:
        f = min(max(float(force_N), self.f_range_N[0]), self.f_range_N[1])
        v = float(np.polyval(self.load_coef if loading else self.unload_coef, f))
        return max(v, 0.0)

    def speed_for_rate(self, force_N: float, rate_N_per_s: float) -> float:
        """The insertion speed (m/s) that changes the force at ``rate_N_per_s`` at ``force_N``."""
        if rate_N_per_s == 0.0:
            return 0.0
        return self.dx_dF_m_per_N(force_N, rate_N_per_s > 0) * rate_N_per_s

    def speed_of_duty(self, duty_pwm: float) -> float:
        """A duty read as a speed demand over the motor's linear range, ``v_max · u / (255 −
        dead band)`` (m/s): what a PD's output asks for once the dead band is bridged."""
        return self.max_speed_m_per_s * duty_pwm / (255.0 - self.dead_band_pwm)

    def duty_for_rate(self, force_N: float, rate_N_per_s: float) -> float:
        """The duty that changes the force at ``rate_N_per_s`` at ``force_N`` (signed PWM)."""
        return self.duty_for_speed(self.speed_for_rate(force_N, rate_N_per_s))

    def duty_for_speed(self, v: float) -> float:
        """The duty that drives the insertion at ``v`` m/s (the speed map inverted, signed)."""
        if v == 0.0:
            return 0.0
        # the dead band is bridged smoothly: in full above dead_band_blend_m_per_s, in
        # proportion below (a jump of ±dead band at every sign change of a small, noisy rate
        # would chatter)
        blend = min(abs(v) / self.dead_band_blend_m_per_s, 1.0)
        mag = (self.dead_band_pwm * blend
               + abs(v) / self.max_speed_m_per_s * (255.0 - self.dead_band_pwm))
        return math.copysign(min(mag, 255.0), v)

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    def save(self, path: str | Path) -> Path:
        """JSON (no pickle)."""
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")
        return path

    @classmethod
    def from_dict(cls, d: dict) -> PlantModel:
        d = dict(d)
        d["f_range_N"] = tuple(d["f_range_N"])
        return cls(**d)


# ------------------------------------------------------------------------ pd_ff
@dataclass(frozen=True)
class FeedForwardConfig(Validated):
    """Feed-forward settings of ``pd_ff`` / ``repetitive``.

    Parameters
    ----------
    ff_gain : float
        Scale on the model's feed-forward duty (1: trust the model).
    lead_s : float or None
        Look-ahead on the reference for the feed-forward (None: the model's ``lag_s``).
    estimate_delay_s : float or None
        The PD's error is ``F_d(t − estimate_delay_s) − F_est`` (None: the estimate's frame
        age the loop measures at each tick, ``estimate_age_s``, or the camera's latency, one
        frame, ``frame_latency_s``, outside a loop; 0: the plain error).
    bridge_dead_band : bool
        The PD's output is read as a speed demand and added to the feed-forward's speed, and
        the sum goes through the model's inverse speed map (dead band bridged, as the
        feed-forward alone does). Without it the PD's duty is added to the feed-forward's duty
        as it is, so on a level or a step (no feed-forward) the PD stalls wherever its output
        is inside the dead band: a standing error of up to ``dead band / Kp`` (20 / 1565 =
        0.013 N with the auto-tuned gains). Off by default: near zero error the bridged map's
        slope is ``1 + dead band / (blend speed as duty)`` (about 3) times the PD's, which with
        the PD of the fault tests at 100 ms (Kp 1300, Kd 35) overshoots the 1 Hz sine into the
        ceiling; the hybrid controller's force phase (a step, no feed-forward) turns it on.
    """

    ff_gain: float = 1.0
    lead_s: float | None = None
    estimate_delay_s: float | None = None
    bridge_dead_band: bool = False

    _prefix = "FeedForwardConfig"
    _constraints = {"ff_gain": Real(0.0, 5.0), "lead_s": Optional(NONNEG),
                    "estimate_delay_s": Optional(NONNEG), "bridge_dead_band": Flag()}


class PDFeedForwardController(PDController):
    """``pd_ff``: PD on the delay-matched error plus the model's feed-forward (module notes)."""

    name = "pd_ff"

    def __init__(self, pd: PDConfig | None = None, model: PlantModel | None = None,
                 ff: FeedForwardConfig | None = None, *, frame_latency_s: float = 1 / 30
                 ) -> None:
        super().__init__(pd)
        if model is None:
            raise ValueError("pd_ff needs an identified PlantModel (see identify_plant)")
        self.model = model
        self.ff = ff or FeedForwardConfig()
        self.lead_s = self.model.lag_s if self.ff.lead_s is None else self.ff.lead_s
        self.frame_latency_s = float(frame_latency_s)
        self._ref: Reference | None = None

    @property
    def delay_s(self) -> float:
        """The delay of the PD's reference now (see ``FeedForwardConfig.estimate_delay_s``)."""
        if self.ff.estimate_delay_s is not None:
            return self.ff.estimate_delay_s
        return self.frame_latency_s if self.estimate_age_s is None else self.estimate_age_s

    def start(self, reference: Reference | None) -> None:
        super().start(reference)
        self._ref = reference
        self.last_ff_pwm = 0.0

    def feed_forward(self, t_s: float) -> float:
        if self._ref is None:
            return 0.0
        t = t_s + self.lead_s
        rate = reference_rate_N_per_s(self._ref, t)
        return self.ff.ff_gain * self.model.duty_for_rate(self._ref(t), rate)

    def _combine(self, u_pd: float, force_N: float, rate_N_per_s: float) -> float:
        """PD plus feed-forward of ``rate_N_per_s`` at ``force_N`` (see ``bridge_dead_band``);
        sets ``last_ff_pwm`` (the feed-forward's own duty, for the log)."""
        m = self.model
        self.last_ff_pwm = self.ff.ff_gain * m.duty_for_rate(force_N, rate_N_per_s)
        if not self.ff.bridge_dead_band:
            u = u_pd + self.last_ff_pwm
        else:
            u = m.duty_for_speed(m.speed_of_duty(u_pd)
                                 + self.ff.ff_gain * m.speed_for_rate(force_N, rate_N_per_s))
        lim = self.pd.output_limit_pwm
        return max(-lim, min(lim, u))

    def _pd_error_reference(self, t_s: float, f_desired_N: float) -> float:
        if self._ref is None or self.delay_s == 0.0 or self._ref.kind != "sine":
            return f_desired_N  # steps and levels: the plain error (no delayed jump)
        return self._ref(max(t_s - self.delay_s, 0.0))

    def step(self, t_s: float, f_desired_N: float, f_estimated_N: float) -> float:
        _check_finite(f_desired_N, f_estimated_N)
        u_pd = self._pd.update(self._pd_error_reference(t_s, f_desired_N), f_estimated_N)
        if self._ref is None:
            return self._combine(u_pd, 0.0, 0.0)
        t = t_s + self.lead_s
        return self._combine(u_pd, self._ref(t), reference_rate_N_per_s(self._ref, t))

    def describe(self) -> dict:
        return {**super().describe(), "feed_forward": asdict(self.ff), "lead_s": self.lead_s,
                "estimate_delay_s": (self.ff.estimate_delay_s if self.ff.estimate_delay_s
                                     is not None else "the frame's measured age"),
                "model": self.model.to_dict()}


# ------------------------------------------------------------------------ repetitive
@dataclass(frozen=True)
class RepetitiveConfig(Validated):
    """Learning settings of ``repetitive``.

    Parameters
    ----------
    learning_gain : float
        ``γ`` (0…1]: fraction of a phase sample's error added to its correction each period.
    max_correction_N : float
        Bound on the learned reference correction ``|ΣL| <= max_correction_N``, so the learned
        command can never ask for more than this beyond the reference (which the loop's
        ceiling still bounds).
    q_taps : int
        Length of the zero-phase binomial learning filter ``Q`` (odd, >= 1; 1 = no filter).
    phase_lead_ticks : int or None
        ``m``: the closed loop's delay beyond the estimate's latency, in ticks (None: 1).
    period_s : float or None
        Learned period (None: the reference's period when it is periodic).
    estimate_disturbance_period : bool
        Also learn the disturbance's period, estimated online from the error's spectrum
        (dominant peak in ``disturbance_band_hz``, the reference's frequency excluded).
    disturbance_band_hz : (float, float)
    estimate_after_s : float
        Error history needed before the disturbance period is first estimated (3 s: 3.6 beats
        at 72 /min; the detection needs two successive estimates that agree).
    refine_every_s : float
        After the first estimate, the disturbance period is estimated again this often on the
        whole (longer) record and the memory's period updated (its learned shape stays on the
        phase). The record is the error plus the disturbance memory's correction applied at
        that tick, i.e. the disturbance as it would show uncompensated, so the estimate keeps
        its signal as the memory learns; a refinement looks for the peak within ±10 % of the
        present estimate. A first record of a few seconds places the peak only to a few per
        cent; a memory whose period is off by one tick in 25 drifts a full period in 25 beats
        and cannot converge.
    learn_error_limit_N : float
        Errors beyond this (a level step, a transient) are not learned.
    settle_s : float
        After a step of a step/levels reference, nothing is learned for this long (the step's
        transient does not repeat with the disturbance's period).
    """

    learning_gain: float = 0.5
    max_correction_N: float = 0.08
    q_taps: int = 5
    phase_lead_ticks: int | None = None
    period_s: float | None = None
    estimate_disturbance_period: bool = True
    disturbance_band_hz: tuple = (0.5, 3.0)
    estimate_after_s: float = 3.0
    refine_every_s: float = 1.0
    learn_error_limit_N: float = 0.05
    settle_s: float = 1.0

    _prefix = "RepetitiveConfig"
    _constraints = {"learning_gain": Real(0.0, 1.0), "max_correction_N": Real(0.0, 0.2),
                    "q_taps": Integer(1, 99), "phase_lead_ticks": Optional(Integer(0, 1000)),
                    "period_s": Optional(POSITIVE), "estimate_after_s": POSITIVE,
                    "refine_every_s": POSITIVE, "learn_error_limit_N": POSITIVE, "settle_s": NONNEG}


def _binomial(n: int) -> np.ndarray:
    if n % 2 == 0:
        raise ValueError(f"RepetitiveConfig.q_taps must be odd, got {n}")
    c = np.array([math.comb(n - 1, k) for k in range(n)], float)
    return c / c.sum()


_EPS = 1e-9  # phase round-off (cycles)


class _Memory:
    """One period's learned reference correction on ``N`` phase bins, Q-filtered, bounded.

    The phase is a continuous accumulator (cycles) advanced by ``T / period_s`` every tick, so
    the period need not be a whole number of ticks (a 1.17 Hz heart at 30 ticks/s is 25.6
    ticks) and can be refined while the memory runs (:meth:`set_period`: the learned shape
    stays attached to the phase). Reads interpolate linearly between bins; a learned error is
    shared between the two bins around its phase with the same weights.
    """

    def __init__(self, period_s: float, T: float, q: np.ndarray, gain: float,
                 bound_N: float) -> None:
        self.T = float(T)
        self.N = max(int(round(period_s / T)), 2)
        self.period_s = float(period_s)
        self.L = np.zeros(self.N)
        self.q, self.gain, self.bound_N = q, gain, bound_N
        self.phase = 0.0  # cycles since the memory started (phase 0 = its first tick)
        self.k = 0

    @property
    def ticks_per_period(self) -> float:
        return self.period_s / self.T

    def _bins(self, k_offset: float) -> tuple[int, int, float]:
        x = ((self.phase + k_offset / self.ticks_per_period) % 1.0) * self.N
        i = int(math.floor(x + _EPS))  # phases accumulate round-off: 29.9999999 is bin 30
        w = max(x - i, 0.0)
        return i % self.N, (i + 1) % self.N, w

    def at(self, k_offset: float) -> float:
        """The correction at tick ``k + k_offset`` (linear interpolation between bins)."""
        i, j, w = self._bins(k_offset)
        return float((1 - w) * self.L[i] + w * self.L[j])

    def set_period(self, period_s: float) -> None:
        """A refined period: same phase, the bins resampled when their number changes."""
        n = max(int(round(period_s / self.T)), 2)
        if n != self.N:
            x_old = np.arange(self.N + 1) / self.N
            self.L = np.interp(np.arange(n) / n, x_old, np.concatenate([self.L, self.L[:1]]))
            self.N = n
        self.period_s = float(period_s)

    def learn(self, e_N: float, k_back: int, valid: bool) -> None:
        """Add ``gain · e`` at the phase ``k_back`` ticks ago; filter once per period."""
        if valid and self.k >= k_back:
            i, j, w = self._bins(-k_back)
            for b, wb in ((i, 1 - w), (j, w)):
                self.L[b] = min(max(self.L[b] + wb * self.gain * e_N, -self.bound_N),
                                self.bound_N)
        before = self.phase
        self.phase += 1.0 / self.ticks_per_period
        if math.floor(self.phase + _EPS) > math.floor(before + _EPS):  # a period ended
            h = len(self.q) // 2
            if h:
                ext = np.concatenate([self.L[-h:], self.L, self.L[:h]])
                self.L = np.convolve(ext, self.q, mode="valid")
            np.clip(self.L, -self.bound_N, self.bound_N, out=self.L)
        self.k += 1


def dominant_period_s(x: np.ndarray, T: float, band_hz=(0.5, 3.0), exclude_hz=(), *,
                      min_amplitude_N: float = 0.0015, min_peak_ratio: float = 4.0
                      ) -> float | None:
    """Period of the strongest spectral peak of ``x`` (sampled every ``T`` s) in ``band_hz``,
    removing each of ``exclude_hz`` and their harmonics (least squares) and excluding ±0.1 Hz
    around them.

    None when the record is too short or the peak is not a periodic disturbance: its amplitude
    below ``min_amplitude_N`` or less than ``min_peak_ratio`` × the band's median (noise).
    """
    x = np.asarray(x, float)
    ok_x = np.isfinite(x)
    if ok_x.sum() < 16:
        return None
    # remove the excluded frequencies (the reference's residual) by least squares first, so
    # their leakage does not mask a disturbance close by (1.2 Hz heartbeat beside a 1 Hz sine).
    # Samples left out (NaN: transients) keep their place in time (set to 0 after the fit):
    # dropping them would shorten the time axis and bias the period low.
    tt = np.arange(x.size) * T
    cols = [np.ones(x.size)]
    for f0 in exclude_hz:
        for h in range(1, 6):
            cols += [np.sin(2 * np.pi * h * f0 * tt), np.cos(2 * np.pi * h * f0 * tt)]
    A = np.column_stack(cols)
    coef = np.linalg.lstsq(A[ok_x], x[ok_x], rcond=None)[0]
    x = np.where(ok_x, np.nan_to_num(x) - A @ coef, 0.0)
    w = np.hanning(x.size)
    x = x * w
    nfft = 8 * int(2 ** math.ceil(math.log2(x.size)))
    spec = np.abs(np.fft.rfft(x, nfft))
    f = np.fft.rfftfreq(nfft, T)
    ok = (f >= band_hz[0]) & (f <= band_hz[1])
    for f0 in exclude_hz:
        for h in range(1, 6):
            ok &= np.abs(f - h * f0) > 0.1
    if not ok.any():
        return None
    i = np.argmax(np.where(ok, spec, -1.0))
    amplitude = 2 * spec[i] / w.sum()
    if amplitude < min_amplitude_N or spec[i] < min_peak_ratio * np.median(spec[ok]):
        return None
    return float(1.0 / f[i])


class RepetitiveController(PDFeedForwardController):
    """``repetitive``: ``pd_ff`` following a learned, bounded reference correction (module notes).

    The learned term modifies the reference that ``pd_ff`` follows, ``r' = r + ΣL``: the loop
    from ``r'`` to the force is close to unity gain with a small delay at the learned
    frequencies (that is what the feed-forward buys), so the update ``L ← Q(L + γ e)`` with
    ``0 < γ <= 1`` converges; the error of each phase sample is ``r − F_est`` matched to the
    estimate's latency, and ``phase_lead_ticks`` adds the closed loop's own delay.
    """

    name = "repetitive"

    def __init__(self, pd: PDConfig | None = None, model: PlantModel | None = None,
                 ff: FeedForwardConfig | None = None, rc: RepetitiveConfig | None = None,
                 **kw) -> None:
        super().__init__(pd, model, ff, **kw)
        self.rc = rc or RepetitiveConfig()
        self._q = _binomial(self.rc.q_taps)
        self.lead_ticks = 1 if self.rc.phase_lead_ticks is None else self.rc.phase_lead_ticks

    def _memory(self, period_s: float) -> _Memory:
        m = _Memory(period_s, self.period_s, self._q, self.rc.learning_gain,
                    self.rc.max_correction_N)
        return m  # its phase 0 is now

    def start(self, reference: Reference | None) -> None:
        super().start(reference)
        self._k = 0
        p = self.rc.period_s or reference_period_s(reference)
        self.memories = [self._memory(p)] if p else []
        self._errors: list[float] = []
        self.disturbance_period_s: float | None = None
        self._disturbance: _Memory | None = None
        self._t_estimated_s: float | None = None
        self._candidate_s: float | None = None
        self.last_correction_N = 0.0
        self._t_change, self._last_fd = 0.0, None

    def _maybe_estimate_period(self) -> None:
        """First detection: every ``refine_every_s / 2`` from ``estimate_after_s``, accepted when
        two successive estimates agree within 5 % (a leakage peak moves, a beat stays); then a
        refinement every ``refine_every_s`` (see :class:`RepetitiveConfig`)."""
        if not self.rc.estimate_disturbance_period:
            return
        t_rec = len(self._errors) * self.period_s
        found = self.disturbance_period_s is not None
        due = (self.rc.estimate_after_s if self._t_estimated_s is None
               else self._t_estimated_s + self.rc.refine_every_s * (1.0 if found else 0.5))
        if t_rec < due - 1e-9:
            return
        self._t_estimated_s = t_rec
        ref_p = reference_period_s(self._ref)
        excl = () if ref_p is None else (1 / ref_p,)
        if not found:
            p = dominant_period_s(np.asarray(self._errors), self.period_s,
                                  self.rc.disturbance_band_hz, excl)
            cand, self._candidate_s = self._candidate_s, p
            if p is None or cand is None or abs(p - cand) > 0.05 * cand:
                return
            self._disturbance = self._memory(p)
            self.memories.append(self._disturbance)
        else:  # a refinement: the peak within ±10 % of the present estimate (not a new one)
            f0 = 1.0 / self.disturbance_period_s
            p = dominant_period_s(np.asarray(self._errors), self.period_s,
                                  (0.9 * f0, 1.1 * f0), excl, min_peak_ratio=0.0)
            if p is None:
                return
            self._disturbance.set_period(p)
        self.disturbance_period_s = p

    def _correction(self, k_offset: float) -> float:
        c = sum(m.at(k_offset) for m in self.memories)
        return max(-self.rc.max_correction_N, min(self.rc.max_correction_N, c))

    @property
    def delay_ticks(self) -> int:
        """The estimate's age in ticks (the memory's phase offset of that error)."""
        return int(round(self.delay_s / self.period_s))

    def step(self, t_s: float, f_desired_N: float, f_estimated_N: float) -> float:
        _check_finite(f_desired_N, f_estimated_N)
        T = self.period_s
        # error of the phase the estimate shows (its age), against the true reference
        r_seen = self._pd_error_reference(t_s, f_desired_N)
        delay_ticks = self.delay_ticks
        e = r_seen - f_estimated_N
        r_pd = r_seen + self._correction(-delay_ticks)
        u_pd = self._pd.update(r_pd, f_estimated_N)
        # feed-forward of the modified reference: r's analytic rate plus the correction's
        f_ff, rate = 0.0, 0.0
        if self._ref is not None:
            t = t_s + self.lead_s
            kl = self.lead_s / T
            c_rate = (self._correction(kl + 1) - self._correction(kl - 1)) / (2 * T)
            rate = reference_rate_N_per_s(self._ref, t) + c_rate
            f_ff = self._ref(t) + self._correction(kl)
        if self._ref is not None and self._ref.kind != "sine" and f_desired_N != self._last_fd:
            self._t_change = t_s  # a level step: its transient is not the disturbance
        self._last_fd = f_desired_N
        periodic_part = self._ref is not None and (
            t_s >= self._ref.params.get("ramp_s", 0.0) if self._ref.kind == "sine"
            else t_s - self._t_change >= self.rc.settle_s)
        small = abs(e) < self.rc.learn_error_limit_N
        learn = periodic_part and small
        # the disturbance is not tied to the reference: its memory also learns during a sine's
        # ramp (a level step's transient is still left out)
        learn_dist = small and (periodic_part or self._ref is None or self._ref.kind == "sine")
        # the disturbance's period is estimated from every tick's error (the heartbeat beats
        # during the sine's approach too), transients beyond the learning limit left out; the
        # disturbance memory's own correction is added back (refine_every_s)
        d = e + (self._disturbance.at(-delay_ticks) if self._disturbance is not None else 0.0)
        self._errors.append(d if abs(e) < self.rc.learn_error_limit_N else np.nan)
        self._maybe_estimate_period()
        for m in self.memories:
            m.learn(e, delay_ticks + self.lead_ticks,
                    learn_dist if m is self._disturbance else learn)
        self._k += 1
        self.last_correction_N = self._correction(0)
        return self._combine(u_pd, f_ff, rate)

    def describe(self) -> dict:
        return {**super().describe(), "repetitive": asdict(self.rc),
                "learned_periods_s": [m.period_s for m in getattr(self, "memories", [])],
                "phase_lead_ticks": self.lead_ticks}


# ------------------------------------------------------------------------ factory
def make_controller(name: str, pd: PDConfig | None = None, *, model: PlantModel | None = None,
                    ff: FeedForwardConfig | None = None, rc: RepetitiveConfig | None = None,
                    **kw) -> ForceController:
    """A controller by name (:data:`CONTROLLERS`).

    Raises
    ------
    ValueError
        Unknown name, or ``pd_ff``/``repetitive`` without a plant model.
    """
    if name == "pd":
        return PDController(pd)
    if name == "pd_ff":
        return PDFeedForwardController(pd, model, ff, **kw)
    if name == "repetitive":
        return RepetitiveController(pd, model, ff, rc, **kw)
    raise ValueError(f"controller must be one of {CONTROLLERS}, got {name!r}")


def as_controller(obj) -> ForceController:
    """A :class:`ForceController` from a controller, a :class:`PDConfig` or None (default PD)."""
    if obj is None or isinstance(obj, PDConfig):
        return PDController(obj)
    if isinstance(obj, ForceController):
        return obj
    raise TypeError(f"controller must be a ForceController or a PDConfig, got {type(obj)!r}")
