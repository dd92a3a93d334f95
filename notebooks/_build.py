"""Generate the notebooks of ``notebooks/`` from the cell sources in ``notebooks/_cells/``.

    python notebooks/_build.py            # rewrite every notebook (stored without outputs)
    python notebooks/_build.py 01 03      # only those whose file name starts so

Each ``notebooks/_cells/NN_name.py`` is a plain Python file split into cells by lines of
the form ``# %% [markdown]`` (a markdown cell: the following comment lines, ``# `` removed)
and ``# %%`` (a code cell), the "percent" format of Jupytext, VS Code and Spyder. The
``.ipynb`` files are generated: edit the cell sources and rerun this script, then
``python notebooks/strip_outputs.py --check`` (the generated files are already stripped).
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent
CELLS = HERE / "_cells"

_MARKER = re.compile(r"^# %%(?P<md> \[markdown\])?\s*$")


def parse_cells(text: str) -> list[tuple[str, str]]:
    """``[(kind, source)]`` from percent-format text (kind ``"markdown"`` or ``"code"``)."""
    cells: list[tuple[str, list[str]]] = []
    for line in text.splitlines():
        m = _MARKER.match(line)
        if m:
            cells.append(("markdown" if m.group("md") else "code", []))
            continue
        if not cells:  # a preamble before the first marker is not part of the notebook
            continue
        kind, lines = cells[-1]
        if kind == "markdown":
            if line.strip() == "#":
                line = ""
            elif line.startswith("# "):
                line = line[2:]
            elif line.strip():
                raise ValueError(f"markdown cell line does not start with '# ': {line!r}")
        lines.append(line)
    out = []
    for kind, lines in cells:
        while lines and not lines[-1].strip():
            lines.pop()
        while lines and not lines[0].strip():
            lines.pop(0)
        if lines:
            out.append((kind, "\n".join(lines)))
    return out


def notebook_from(source: Path) -> nbformat.NotebookNode:
    """The (stripped) notebook generated from one cell-source file."""
    nb = new_notebook()
    nb.metadata["kernelspec"] = {"display_name": "Python 3", "language": "python",
                                 "name": "python3"}
    nb.metadata["language_info"] = {"name": "python"}
    for kind, src in parse_cells(source.read_text(encoding="utf-8")):
        cell = new_markdown_cell(src) if kind == "markdown" else new_code_cell(src)
        cell.pop("id", None)
        nb.cells.append(cell)
    # nbformat 4.5 wants cell ids; make them stable (not random) so regenerating an
    # unchanged source gives an identical file.
    for i, cell in enumerate(nb.cells):
        cell["id"] = f"{source.stem[:2]}-{i:03d}"
    nbformat.validate(nb)
    return nb


def build(source: Path, target_dir: Path = HERE) -> Path:
    """Write ``target_dir/<source stem>.ipynb`` from ``source``; returns its path."""
    target = target_dir / (source.stem + ".ipynb")
    nbformat.write(notebook_from(source), target)
    return target


def main(argv: list[str]) -> int:
    sources = sorted(CELLS.glob("[0-9][0-9]_*.py"))
    if argv:
        sources = [s for s in sources if any(s.name.startswith(a) for a in argv)]
    for s in sources:
        print(f"wrote {build(s).relative_to(HERE.parent)}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
