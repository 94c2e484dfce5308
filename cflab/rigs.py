"""``open_rig``: the one place that picks the twin or the bench behind the device interfaces."""

from __future__ import annotations

from pathlib import Path

from .config import RigConfig, load_config
from .devices import Rig

__all__ = ["open_rig"]


def open_rig(config: RigConfig | str | Path | None = None, *, backend: str | None = None,
             seed: int = 0) -> Rig:
    """Open a rig.

    Parameters
    ----------
    config : RigConfig or path, optional
        The rig configuration, or a TOML/JSON rig file. Default: the twin's defaults.
    backend : {"twin", "hardware"}, optional
        Overrides ``config.backend``.
    seed : int
        Seed of the twin's noise (ignored by hardware).
    """
    if config is None:
        config = RigConfig()
    elif not isinstance(config, RigConfig):
        config = load_config(config)
    backend = backend or config.backend
    if backend == "twin":
        from .sim.twin import open_twin_rig

        if config.backend != "twin":
            config = RigConfig(**{**config.__dict__, "backend": "twin"})
        return open_twin_rig(config, seed)
    if backend == "hardware":
        raise NotImplementedError(
            "the hardware backend's drivers (serial firmware link, NI DAQ, camera, servos) are "
            "not implemented yet; use backend='twin'")
    raise ValueError(f"backend must be 'twin' or 'hardware', got {backend!r}")
