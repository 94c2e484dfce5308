"""The thesis's PD force law (Fig 4.4): ``u = Kp·e + Kd·de/dt`` on ``e = F_desired − F_estimated``.

The controlled contact force is the magnitude ``|F| = hypot(fx, fy)`` of the estimated tip
force (the thesis's Fx, Fy estimate; the surface pushes the tip along its normal plus friction,
so the magnitude is the contact force). The derivative acts on a first-order-filtered error
(time constant ``derivative_filter_s``, discretised exactly at the controller period), and the
output is clamped to ``±output_limit_pwm`` (signed duty: the sign is the H-bridge's direction).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from cflab._validation import NONNEG, POSITIVE, Real, Validated

__all__ = ["PDConfig", "PDForceController"]


@dataclass(frozen=True)
class PDConfig(Validated):
    """PD gains and timing.

    Parameters
    ----------
    kp_pwm_per_N : float
        Proportional gain, PWM counts per newton of error (>= 0).
    kd_pwm_s_per_N : float
        Derivative gain, PWM counts per (N/s) of error rate (>= 0).
    period_s : float
        Controller period (the thesis: 0.1 s; one camera frame: 1/30 s).
    derivative_filter_s : float
        Time constant of the first-order filter on the error before differentiation (>= 0;
        0 differentiates the raw error).
    output_limit_pwm : float
        Output clamp, ``|u| <= output_limit_pwm`` (<= 255, the H-bridge's 8-bit duty).
    """

    kp_pwm_per_N: float = 1500.0
    kd_pwm_s_per_N: float = 50.0
    period_s: float = 0.1
    derivative_filter_s: float = 0.05
    output_limit_pwm: float = 255.0

    _prefix = "PDConfig"
    _constraints = {"kp_pwm_per_N": NONNEG, "kd_pwm_s_per_N": NONNEG, "period_s": POSITIVE,
                    "derivative_filter_s": NONNEG,
                    "output_limit_pwm": Real(0.0, 255.0, lo_open=True)}


class PDForceController:
    """Discrete PD on the force error, output clamped.

    Parameters
    ----------
    config : PDConfig

    Notes
    -----
    At step ``k`` with error ``e_k = F_d − F_est`` (N): ``ē_k = ē_{k−1} + a (e_k − ē_{k−1})``
    with ``a = 1 − exp(−T/τ)`` (``a = 1`` for τ = 0), ``u_k = Kp e_k + Kd (ē_k − ē_{k−1}) / T``,
    clamped to ``±output_limit_pwm``. The first step has no derivative term.

    Examples
    --------
    >>> from cflab import PDConfig, PDForceController
    >>> pd = PDForceController(PDConfig(kp_pwm_per_N=1000.0, kd_pwm_s_per_N=0.0, period_s=0.1))
    >>> pd.update(0.2, 0.1)                          # 0.1 N short of 0.2 N: push with PWM 100
    100.0
    >>> pd.update(0.2, -5.0)                         # the command is clamped to the PWM range
    255.0
    """

    def __init__(self, config: PDConfig | None = None) -> None:
        self.config = config or PDConfig()
        c = self.config
        self._a = 1.0 if c.derivative_filter_s == 0 else 1.0 - math.exp(-c.period_s
                                                                        / c.derivative_filter_s)
        self.reset()

    def reset(self) -> None:
        """Forget the error history."""
        self._ef: float | None = None
        self.last_error_N = 0.0
        self.last_output_pwm = 0.0

    def update(self, f_desired_N: float, f_estimated_N: float) -> float:
        """One controller step; returns the clamped signed duty (float, PWM counts).

        Raises
        ------
        ValueError
            On a non-finite force (the loop's safety layer handles NaN estimates before this).
        """
        if not (math.isfinite(f_desired_N) and math.isfinite(f_estimated_N)):
            raise ValueError(f"PD update needs finite forces, got desired={f_desired_N!r}, "
                             f"estimated={f_estimated_N!r}")
        c = self.config
        e = float(f_desired_N) - float(f_estimated_N)
        if self._ef is None:
            self._ef = e
            de = 0.0
        else:
            ef = self._ef + self._a * (e - self._ef)
            de = (ef - self._ef) / c.period_s
            self._ef = ef
        u = c.kp_pwm_per_N * e + c.kd_pwm_s_per_N * de
        lim = c.output_limit_pwm
        u = max(-lim, min(lim, u))
        self.last_error_N, self.last_output_pwm = e, u
        return u
