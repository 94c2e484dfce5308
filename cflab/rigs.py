"""``open_rig``: the one place that picks the twin or the bench behind the device interfaces."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from .config import RigConfig, load_config
from .devices import Rig

__all__ = ["open_rig"]


def open_rig(config: RigConfig | str | Path | None = None, *, backend: str | None = None,
             seed: int = 0, base_dir: str | Path | None = None) -> Rig:
    """Open a rig.

    Parameters
    ----------
    config : RigConfig or path, optional
        The rig configuration, or a TOML/JSON rig file. Default: the twin's defaults.
    backend : {"twin", "hardware"}, optional
        Overrides ``config.backend``.
    seed : int
        Seed of the twin's noise (and of the virtual bench's DAQ stand-in).
    base_dir : path, optional
        Folder for relative file names in the ``[hardware]`` section; default the rig file's
        folder (or the working directory for a ``RigConfig``).

    Returns
    -------
    Rig
        The twin, or a :class:`cflab.hardware.bench.BenchRig` (camera, sensor, stage, wall
        clock, motor, heartbeat, servos ``{"roll", "knob"}``).

    Raises
    ------
    ValueError
        Bad backend, or a rig file with a wrong or missing field (file and field named).
    cflab.devices.DeviceError
        A bench part cannot be opened (the message names it).
    """
    if config is None:
        config = RigConfig()
    elif not isinstance(config, RigConfig):
        path = Path(config)
        config = load_config(path)
        if base_dir is None:
            base_dir = path.resolve().parent
        if (backend or config.backend) == "hardware" and config.hardware is None:
            raise ValueError(f"{path}: rig.hardware: missing; the hardware backend needs a "
                             "[hardware] section (serial, daq, camera, servos)")
    backend = backend or config.backend
    if backend == "twin":
        from .sim.twin import open_twin_rig

        if config.backend != "twin":
            config = dataclasses.replace(config, backend="twin")
        return open_twin_rig(config, seed)
    if backend == "hardware":
        from .hardware.bench import open_bench_rig

        if config.backend != "hardware":
            config = dataclasses.replace(config, backend="hardware")
        return open_bench_rig(config, base_dir=base_dir, seed=seed)
    raise ValueError(f"backend must be 'twin' or 'hardware', got {backend!r}")
