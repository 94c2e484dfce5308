"""``figures/REPORT.md``: each reproduced thesis figure/table, our counterpart, numbers side by
side.

Each notebook records its rows in a fragment ``figures/report/<notebook>.json`` through a
:class:`ReportSection`; :func:`write_report` assembles all fragments, in notebook order, into
``figures/REPORT.md``. Thesis values are always labelled as quoted from the thesis; our values
are whatever the code computed in that run.

Every number row says how "ours" came about (:data:`BASES`): ``measured`` (the run computed
it and it could have come out otherwise), ``by construction`` (it equals the thesis's because
the twin was built or placed to give it, e.g. the calibration of a camera the twin renders with
the thesis's intrinsics) or ``input`` (a configuration value the run was given, e.g. the number
of samples). A row beside a thesis value (its ``thesis_quoted`` says ``(quoted)``) must state
its basis; other rows default to ``measured``.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path

from cflab import __version__
from cflab._io import atomic_write_text

__all__ = ["ReportSection", "write_report", "BASES"]

#: How a reported number came about (see the module notes).
BASES = ("measured", "by construction", "input")

log = logging.getLogger(__name__)


@dataclass
class _Figure:
    thesis_ref: str
    path: str
    caption: str


@dataclass
class _Number:
    thesis_ref: str
    quantity: str
    ours: str
    thesis_quoted: str
    note: str = ""
    basis: str = "measured"


@dataclass
class ReportSection:
    """Rows one notebook contributes to REPORT.md.

    Parameters
    ----------
    notebook : str
        Notebook stem, e.g. ``"02_data_acquisition"`` (orders the sections).
    title : str
        Section heading.
    figures_dir : path
        Where figures and the ``report/`` fragments live.
    backend : str
        ``"twin"`` or ``"hardware"``; twin sections say so.
    quick : bool
        Whether the notebook ran in quick mode (small sizes): such numbers are marked.
    """

    notebook: str
    title: str
    figures_dir: str | Path = "figures"
    backend: str = "twin"
    quick: bool = False
    figures: list = field(default_factory=list)
    numbers: list = field(default_factory=list)
    notes: list = field(default_factory=list)

    def figure(self, thesis_ref: str, path: str | Path, caption: str) -> None:
        """Record a figure file (inside ``figures_dir``) as the counterpart of ``thesis_ref``."""
        path = Path(path)
        try:
            rel = path.resolve().relative_to(Path(self.figures_dir).resolve())
        except ValueError:
            rel = path
        self.figures.append(_Figure(thesis_ref, str(rel), caption))

    def number(
        self,
        thesis_ref: str,
        quantity: str,
        ours: str,
        thesis_quoted: str = "–",
        note: str = "",
        *,
        basis: str | None = None,
    ) -> None:
        """Record a headline number: ours beside the value quoted from the thesis (as text).

        ``basis`` is one of :data:`BASES`; it is required when ``thesis_quoted`` holds a thesis
        value (contains ``(quoted)``), and defaults to ``measured`` otherwise.
        """
        if basis is None:
            if "(quoted" in str(thesis_quoted):
                raise ValueError(
                    f"report row {quantity!r} stands beside a thesis value "
                    f"({thesis_quoted}): say basis='measured', 'by construction' "
                    "or 'input'"
                )
            basis = "measured"
        if basis not in BASES:
            raise ValueError(
                f"report row {quantity!r}: basis must be one of {BASES}, got {basis!r}"
            )
        self.numbers.append(
            _Number(thesis_ref, quantity, str(ours), str(thesis_quoted), note, basis)
        )

    def to_pandas(self, refs: str | tuple[str, ...] | None = None, *,
                  quoted_only: bool = False):
        """The recorded numbers as a table: ``thesis ref``, ``quantity``, ``ours``,
        ``thesis (quoted)``, ``basis``, ``note`` — what a notebook displays after a result.

        Parameters
        ----------
        refs : str or tuple of str, optional
            Only rows whose thesis reference starts with one of these (e.g. ``"Fig 4.7"``).
        quoted_only : bool
            Only rows that stand beside a value quoted from the thesis.

        >>> s = ReportSection("99_demo", "Demo")
        >>> s.number("Fig 9.9", "MAE (N)", "0.0123", "0.012 (quoted)", basis="measured")
        >>> s.number("—", "samples", 80)
        >>> s.to_pandas(quoted_only=True)[["quantity", "ours", "thesis (quoted)"]]
          quantity    ours thesis (quoted)
        0  MAE (N)  0.0123           0.012
        """
        import pandas as pd

        if isinstance(refs, str):
            refs = (refs,)
        rows = [n for n in self.numbers
                if (refs is None or str(n.thesis_ref).startswith(refs))
                and (not quoted_only or "(quoted" in n.thesis_quoted)]
        return pd.DataFrame(
            [{"thesis ref": n.thesis_ref, "quantity": n.quantity, "ours": n.ours,
              "thesis (quoted)": n.thesis_quoted.replace(" (quoted)", ""), "basis": n.basis,
              "note": n.note} for n in rows],
            columns=["thesis ref", "quantity", "ours", "thesis (quoted)", "basis", "note"])

    def note(self, text: str) -> None:
        """A free-text remark (e.g. which thesis findings hold on our data)."""
        self.notes.append(text)

    def save(self) -> Path:
        """Write this section's fragment ``figures_dir/report/<notebook>.json``."""
        out = Path(self.figures_dir) / "report"
        out.mkdir(parents=True, exist_ok=True)
        path = out / f"{self.notebook}.json"
        data = {
            "notebook": self.notebook,
            "title": self.title,
            "backend": self.backend,
            "quick": self.quick,
            "cflab_version": __version__,
            "figures": [asdict(f) for f in self.figures],
            "numbers": [asdict(n) for n in self.numbers],
            "notes": list(self.notes),
        }
        atomic_write_text(path, json.dumps(data, indent=2) + "\n")
        log.info("report fragment %s", path)
        return path


def _cell(text) -> str:
    """Markdown table cell: pipes escaped, newlines folded."""
    return str(text).replace("|", "\\|").replace("\n", " ")


def write_report(figures_dir: str | Path = "figures") -> Path:
    """Assemble all fragments under ``figures_dir/report/`` into ``figures_dir/REPORT.md``."""
    figures_dir = Path(figures_dir)
    frags = sorted((figures_dir / "report").glob("*.json"))
    lines = [
        "# cflab reproduction report",
        "",
        f"Generated by `make reproduce` with cflab {__version__} on "
        f"{_dt.datetime.now(_dt.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}. "
        "Columns headed *thesis (quoted)* are copied from the thesis text (DIGEST.md) for "
        "comparison; every other number was computed by this run. Sections run on the digital "
        "twin are twin results, not bench measurements.",
        "",
        "The *basis* column says how each of our numbers came about: **measured** (computed by "
        "the run; it could have come out otherwise), **by construction** (it agrees with the "
        "thesis because the twin was built or placed to produce it, so the agreement is not "
        "evidence) or **input** (a configuration value the run was given, not a result).",
        "",
    ]
    pages = sorted((figures_dir / "notebooks").glob("*.html"))
    if pages:
        lines += ["Executed notebooks (HTML, browsable without running anything): "
                  + ", ".join(f"[{p.stem}](notebooks/{p.name})" for p in pages) + ".", ""]
    if not frags:
        lines.append("_No notebook has recorded results yet._")
    for frag in frags:
        d = json.loads(frag.read_text(encoding="utf-8"))
        tags = []
        if d.get("backend") == "twin":
            tags.append("digital twin")
        if d.get("quick"):
            tags.append("QUICK MODE: reduced sizes, numbers not comparable")
        tag = f" ({'; '.join(tags)})" if tags else ""
        lines += [f"## {d['title']} — `{d['notebook']}.ipynb`{tag}", ""]
        page = figures_dir / "notebooks" / f"{d['notebook']}.html"
        if page.exists():
            lines += [f"Executed notebook: [notebooks/{page.name}](notebooks/{page.name})", ""]
        if d["figures"]:
            lines += ["| thesis | ours | what |", "|---|---|---|"]
            lines += [
                f"| {_cell(f['thesis_ref'])} | [{f['path']}]({f['path']}) | {_cell(f['caption'])} |"
                for f in d["figures"]
            ]
            lines.append("")
        if d["numbers"]:
            lines += [
                "| thesis ref | quantity | ours | thesis (quoted) | basis | note |",
                "|---|---|---|---|---|---|",
            ]
            lines += [
                f"| {_cell(n['thesis_ref'])} | {_cell(n['quantity'])} | {_cell(n['ours'])} | "
                f"{_cell(n['thesis_quoted'])} | {_cell(n.get('basis', 'measured'))} | "
                f"{_cell(n['note'])} |"
                for n in d["numbers"]
            ]
            lines.append("")
        for note in d["notes"]:
            lines += [note, ""]
    path = figures_dir / "REPORT.md"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    log.info("wrote %s from %d fragment(s)", path, len(frags))
    return path
