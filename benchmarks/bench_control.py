"""Control loop cost: estimator (features + network) plus PD per frame (target << 33 ms)."""

from __future__ import annotations

import tempfile
from pathlib import Path

from benchmarks.common import Result, measure


def run() -> list[Result]:
    from cflab.control import PDConfig, PDForceController
    from cflab.experiments.prepare import load_or_train_estimator
    from cflab.sim.manipulator import open_manipulator_twin

    data = Path(tempfile.gettempdir()) / "cflab-bench-control"
    est = load_or_train_estimator(data, quick=True, seed=0)
    rig = open_manipulator_twin()
    rig.motor.set_pwm(255)
    rig.clock.sleep(0.8)
    rig.motor.set_pwm(0)
    frame = rig.camera.grab()
    ctrl = PDForceController(PDConfig(period_s=1 / 30))

    def tick():
        f = est.predict(frame)
        ctrl.update(0.2, float((f[0] ** 2 + f[1] ** 2) ** 0.5))

    out = [measure("control: estimator + PD per frame", tick, n=300,
                   remark="target well under the 33 ms frame period")]
    out.append(measure("control: PD update alone", lambda: ctrl.update(0.2, 0.1), n=2000))
    out.append(measure("control: twin frame render (not part of the loop on hardware)",
                       lambda: rig.twin.render_frame(rig.twin.delivered_frame()), n=50))
    return out
