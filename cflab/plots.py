"""Plot helpers shared by the notebooks; every figure is saved through :func:`save_figure`."""

from __future__ import annotations

import logging
from pathlib import Path

__all__ = ["save_figure", "TWIN_LABEL"]

log = logging.getLogger(__name__)

#: Printed on every figure made from digital-twin data, so nobody mistakes it for bench data.
TWIN_LABEL = "cflab digital twin (simulated data)"


def save_figure(fig, name: str, figures_dir: str | Path = "figures", *, twin: bool = True,
                dpi: int = 120) -> Path:
    """Save ``fig`` as ``figures_dir/name.png`` and return the path.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    name : str
        File stem, e.g. ``"fig_2_6_sample_frames"``.
    figures_dir : path
        Output folder (created if missing).
    twin : bool
        Stamp the figure with :data:`TWIN_LABEL` (results from the twin say so).
    dpi : int
        Resolution.
    """
    if not name or "/" in name or name.endswith(".png"):
        raise ValueError(f"figure name must be a bare file stem, got {name!r}")
    out = Path(figures_dir)
    out.mkdir(parents=True, exist_ok=True)
    if twin:
        fig.text(0.995, 0.005, TWIN_LABEL, ha="right", va="bottom", fontsize=7, color="0.4")
    path = out / f"{name}.png"
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    log.info("saved %s", path)
    return path
