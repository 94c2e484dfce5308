"""Developer helper: write a notebook from a list of (kind, source) cells.

Usage from a one-off script: ``from tools.nb import write; write(path, cells)``. The first code
cell is tagged ``parameters`` (papermill). Notebooks are committed without outputs.
"""

from __future__ import annotations

import nbformat


def write(path, cells):
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3",
                                 "language": "python"}
    nb.metadata["language_info"] = {"name": "python"}
    first_code = True
    for kind, src in cells:
        src = src.strip("\n")
        if kind == "md":
            nb.cells.append(nbformat.v4.new_markdown_cell(src))
        else:
            c = nbformat.v4.new_code_cell(src)
            if first_code:
                c.metadata["tags"] = ["parameters"]
                first_code = False
            nb.cells.append(c)
    nbformat.validate(nb)
    nbformat.write(nb, path)
