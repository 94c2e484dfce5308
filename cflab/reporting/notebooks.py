"""Execute the numbered notebooks headless (papermill), as ``make reproduce`` and the tests do.

A notebook's first code cell is tagged ``parameters``; papermill injects overrides after it
(``QUICK=True`` in the tests, data/figure folders). A cell that raises makes
:func:`run_notebook` raise :class:`papermill.PapermillExecutionError`, so a failing notebook
fails the suite and the reproduction.
"""

from __future__ import annotations

import logging
import os
import re
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

__all__ = ["NotebookRun", "list_notebooks", "run_notebook", "run_all", "export_html"]

log = logging.getLogger(__name__)

_NUMBERED = re.compile(r"^(\d\d)_.+\.ipynb$")


@dataclass(frozen=True)
class NotebookRun:
    """One executed notebook: where it came from, where the executed copy is, how long it took."""

    source: Path
    output: Path
    parameters: dict
    wall_s: float


def list_notebooks(folder: str | Path) -> list[Path]:
    """The numbered notebooks ``NN_name.ipynb`` of ``folder`` in reading order."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"notebook folder {folder} does not exist")
    return sorted(p for p in folder.iterdir() if _NUMBERED.match(p.name))


def _logged_kernel_manager():
    """An ``AsyncKernelManager`` whose kernel writes its stdout/stderr to ``log_path``."""
    from jupyter_client.manager import AsyncKernelManager
    from traitlets import Unicode

    class CflabLoggedKernelManager(AsyncKernelManager):
        log_path = Unicode("", config=True, help="file for the kernel's stdout and stderr")

        async def _async_launch_kernel(self, kernel_cmd, **kw):
            if self.log_path:
                with open(self.log_path, "ab") as fh:  # the child keeps its own descriptor
                    kw["stdout"] = kw["stderr"] = fh
                    return await super()._async_launch_kernel(kernel_cmd, **kw)
            return await super()._async_launch_kernel(kernel_cmd, **kw)

    return CflabLoggedKernelManager


def run_notebook(source: str | Path, output: str | Path, parameters: dict | None = None,
                 *, timeout_s: float = 1800.0, cwd: str | Path | None = None) -> NotebookRun:
    """Execute ``source`` headless into ``output`` with papermill.

    Parameters
    ----------
    source, output : path
        Notebook to run and where to write the executed copy.
    parameters : dict, optional
        Overrides injected after the cell tagged ``parameters``.
    timeout_s : float
        Per-cell timeout in seconds.
    cwd : path, optional
        Working directory of the kernel; defaults to the notebook's folder, so relative paths
        such as ``../data`` mean the same as in JupyterLab.

    Raises
    ------
    papermill.PapermillExecutionError
        If a cell raises.
    """
    import papermill  # heavy; imported only when notebooks are executed

    source, output = Path(source), Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    parameters = dict(parameters or {})
    env_backup = os.environ.get("MPLBACKEND")
    os.environ["MPLBACKEND"] = "Agg"  # headless
    t0 = time.perf_counter()
    # The kernel talks to us over Unix-domain sockets in a private temporary folder (IPC
    # transport): nothing listens on a network port, not even 127.0.0.1, and ipykernel has no
    # reason to print its "Kernel is running over TCP without encryption" warning.
    sockets = tempfile.TemporaryDirectory(prefix="cflab-kernel-")
    try:
        from traitlets.config import Config

        # Through the client's config, so that the client owns (and shuts down) its kernel.
        # The kernel process's own stdout/stderr (native libraries, ipykernel's log, e.g. the
        # "KeyboardInterrupt caught in kernel" jupyter_client's shutdown interrupt can cause)
        # go to <output>.kernel.log beside the executed copy, not to the terminal.
        kernel_log = output.resolve().with_name(output.stem + ".kernel.log")  # papermill chdirs
        config = Config({"KernelManager": {"transport": "ipc",
                                           "ip": str(Path(sockets.name) / "kernel")},
                         "CflabLoggedKernelManager": {"log_path": str(kernel_log)}})
        log.info("executing %s -> %s with %s", source, output, parameters)
        papermill.execute_notebook(
            str(source), str(output), parameters=parameters, kernel_name="python3", config=config,
            kernel_manager_class=_logged_kernel_manager(),
            cwd=str(cwd or source.parent), progress_bar=False, execution_timeout=timeout_s,
            log_output=False,
        )
    finally:
        sockets.cleanup()
        if env_backup is None:
            os.environ.pop("MPLBACKEND", None)
        else:
            os.environ["MPLBACKEND"] = env_backup
    wall = time.perf_counter() - t0
    log.info("%s done in %.1f s", source.name, wall)
    return NotebookRun(source, output, parameters, wall)


def run_all(folder: str | Path, out_dir: str | Path, parameters: dict | None = None,
            **kwargs) -> list[NotebookRun]:
    """Execute every numbered notebook of ``folder`` in order; stop at the first that fails."""
    runs = []
    for nb in list_notebooks(folder):
        runs.append(run_notebook(nb, Path(out_dir) / nb.name, parameters, **kwargs))
    return runs


def export_html(executed: str | Path, out_dir: str | Path) -> Path:
    """Publish an executed notebook as ``out_dir/<name>.html`` (nbconvert's lab template), so a
    reader can browse its results, figures and tables without running anything.

    Images are embedded; widget views show as their saved state or as plain text.
    """
    from nbconvert import HTMLExporter  # heavy; only when publishing

    from cflab._io import atomic_write_text

    executed = Path(executed)
    body, _ = HTMLExporter(template_name="lab").from_filename(str(executed))
    out = Path(out_dir) / f"{executed.stem}.html"
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, body)
    return out
