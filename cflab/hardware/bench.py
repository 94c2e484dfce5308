"""The real bench behind :class:`cflab.devices.Rig`.

:func:`open_bench_rig` composes the drivers a rig file's ``[hardware]`` section names:

* stage, insertion motor, heartbeat — :class:`cflab.hardware.serial_link.SerialLink` (UNO);
* force sensor — :class:`cflab.hardware.daq.DaqForceSensor` with the ATI calibration file;
* camera — :func:`cflab.hardware.capture.open_camera`;
* servos — :func:`cflab.hardware.dynamixel.open_servos` (``{"roll": ..., "knob": ...}``);
* clock — :class:`cflab.devices.WallClock`.

The software stand-ins for every part (the virtual bench) are in
:mod:`cflab.hardware.emulators`; this module never imports them.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

from cflab.config import RigConfig
from cflab.devices import DeviceError, Rig, WallClock

__all__ = ["open_bench_rig", "watchdog_check"]

log = logging.getLogger(__name__)


def _resolve(base: Path, name: str) -> Path:
    p = Path(name)
    return p if p.is_absolute() else base / p


def open_bench_rig(config: RigConfig, *, base_dir: str | Path | None = None,
                   nidaqmx_factory=None) -> Rig:
    """Open the bench a rig configuration describes.

    Parameters
    ----------
    config : RigConfig
        Must have a ``hardware`` section.
    base_dir : path, optional
        Folder against which relative file names are resolved (the rig file's folder); default
        the working directory.
    nidaqmx_factory : callable, optional
        ``factory(stage, calibration) -> module``: a stand-in for the ``nidaqmx`` package (the
        virtual bench's, given by :func:`cflab.open_rig` for ``daq.driver = "virtual"``);
        default the real package.

    Returns
    -------
    Rig
        With ``extras`` ``link`` (the :class:`SerialLink`), ``ati`` (the parsed calibration
        file) and ``base_dir``.

    Raises
    ------
    ValueError
        No ``hardware`` section.
    DeviceError
        A part cannot be opened (subclasses name it: ``LinkLostError``, ``DaqNotInstalledError``,
        ``CameraError``, ``ServoError``...); everything opened so far is closed again.
    """
    from cflab.hardware.ati import load_ati_calibration
    from cflab.hardware.capture import open_camera
    from cflab.hardware.daq import DaqForceSensor
    from cflab.hardware.dynamixel import open_servos
    from cflab.hardware.serial_link import SerialLink

    hw = config.hardware
    if hw is None:
        raise ValueError("rig.hardware: missing; the hardware backend needs a [hardware] section "
                         "(serial port, DAQ, camera, servos): see README, 'Pointing the notebooks "
                         "at a real rig'")
    base = Path(base_dir) if base_dir is not None else Path.cwd()
    closers: list = []
    clock = WallClock()

    def close_all() -> None:
        while closers:
            try:
                closers.pop()()
            except Exception as exc:  # keep closing the rest
                log.warning("closing a bench device failed: %s", exc)

    try:
        s = hw.serial
        link = SerialLink(s, config.stage, heartbeat=hw.heartbeat)
        closers.append(link.close)
        if s.home_on_open and link.stage.position_steps:
            log.info("%s: stage at %d micro-steps, moving back to the origin", s.port,
                     link.stage.position_steps)
            link.stage.move_steps(-link.stage.position_steps)
        ati = load_ati_calibration(_resolve(base, hw.daq.calibration_file))
        module = None
        if nidaqmx_factory is not None:
            module = nidaqmx_factory(link.stage, ati.calibration)
        elif hw.daq.driver != "nidaqmx":
            raise ValueError(f"hardware.daq.driver = {hw.daq.driver!r} needs its stand-in: open "
                             "this rig file with cflab.open_rig, which provides it")
        sensor = DaqForceSensor(hw.daq, ati.calibration, clock, nidaqmx_module=module)
        closers.append(sensor.close)
        camera = open_camera(hw.camera, base)
        closers.append(camera.close)
        servos: dict = {}
        if hw.servos is not None:
            bus, servos = open_servos(hw.servos)

            def release_servos(servos=servos, bus=bus) -> None:
                for sv in servos.values():
                    try:
                        sv.torque_off()
                    except DeviceError as exc:
                        log.warning("could not switch %s's torque off: %s", sv.name, exc)
                bus.close()

            closers.append(release_servos)
        else:
            log.info("no [hardware.servos] section: the rig has no servos")
    except BaseException:
        close_all()
        raise
    rig = Rig(backend="hardware", camera=camera, sensor=sensor, stage=link.stage, clock=clock,
              config=config, twin=None, motor=link.motor, heartbeat=link.heartbeat,
              servos=servos, extras={"link": link, "ati": ati, "base_dir": base},
              resume_moves_stage=True)
    rig._closers.append(close_all)
    log.info("bench open: board protocol %s, sensor %s, camera %s, servos %s",
             link.hello[:1], ati.serial, getattr(camera, "name", "?"), sorted(servos))
    return rig


def watchdog_check(rig: Rig, pwm: int = 60, *, resolution_ms: float = 2.0,
                   max_trials: int = 16, first_silent_factor: float = 1.5) -> dict:
    """Measure the firmware's motor watchdog: the time from the last host line to duty 0.

    Any valid line resets the watchdog, so the host cannot watch the duty fall without
    feeding it. It measures by trials instead: each trial commands ``pwm`` (the last line),
    stays silent for a chosen interval (the keep-alive is stopped, as in a hung host), then
    sends ``PING``, which reports the duty and the watchdog flag (bit 2): tripped means the
    watchdog stopped the motor within that silent interval, not tripped means it had not yet.
    The first trial is silent for ``first_silent_factor`` (1.5) watchdog periods (it must
    trip), the second for half a period (it must not); then bisection until the bracket is at
    most ``resolution_ms`` wide.
    Silent intervals are measured on the host's monotonic clock between the calls that write
    the ``PWM`` and the ``PING`` lines (the link's transmission delay is the same for both and
    cancels). The motor is stopped after every trial. **Moves the insertion motor briefly**
    (about 3 s in all).

    Returns
    -------
    dict
        ``pwm_running`` (duty read back right after the command), ``pwm_after`` and
        ``tripped`` (after the first trial's ``first_silent_factor`` periods),
        ``watchdog_ms`` (configured), ``silent_ms_lo`` (the
        longest silence that did not trip), ``silent_ms_hi`` (the shortest that did),
        ``silent_ms`` (their midpoint: the measured time from the last host line to duty 0),
        ``trials`` (list of ``(silent_ms, tripped)``).
    """
    link = rig.link
    wd_ms = float(link.config.watchdog_ms)

    def trial(silent_ms: float) -> tuple[float, bool, int]:
        try:
            t0 = time.monotonic()
            rig.motor.set_pwm(pwm)  # the last line before the silence
            link.stop_keepalive()  # the host "hangs": no command reaches the board any more
            time.sleep(max(0.0, t0 + silent_ms / 1000.0 - time.monotonic()))
            t1 = time.monotonic()
            _, pwm_now, flags = link.ping()
        finally:
            rig.motor.stop()
        return (t1 - t0) * 1e3, bool(flags & 4), pwm_now

    rig.motor.set_pwm(pwm)
    try:
        _, pwm_running, _ = link.ping()
    finally:
        rig.motor.stop()
    trials = []
    silent, tripped, pwm_after = trial(first_silent_factor * wd_ms)
    trials.append((silent, tripped))
    lo, hi = float("nan"), (silent if tripped else float("nan"))
    if tripped:
        silent, t, _ = trial(0.5 * wd_ms)
        trials.append((silent, t))
        if not t:
            lo = silent
            while hi - lo > resolution_ms and len(trials) < max_trials:
                silent, t, _ = trial(0.5 * (lo + hi))
                trials.append((silent, t))
                if t:
                    hi = min(hi, silent)
                else:
                    lo = max(lo, silent)
    return {"pwm_running": pwm_running, "pwm_after": pwm_after, "tripped": tripped,
            "watchdog_ms": int(wd_ms), "silent_ms_lo": lo, "silent_ms_hi": hi,
            "silent_ms": 0.5 * (lo + hi), "trials": trials}


