"""Strip outputs, execution counts and run metadata from the notebooks, in place.

    python notebooks/strip_outputs.py               # every notebooks/*.ipynb
    python notebooks/strip_outputs.py A.ipynb ...   # only these
    python notebooks/strip_outputs.py --check       # change nothing; exit 1 and list the
                                                    # notebooks that are not stripped

The notebooks are stored without outputs (``tests/test_notebooks.py`` checks it), so a
diff shows only changes to their sources. Cell sources and ids are kept; removed are
every code cell's outputs and execution count, the per-cell run metadata that Jupyter
and nbclient add (``execution``, ``collapsed``, ``scrolled``), the notebook's widget
state, and the interpreter details in ``language_info`` (only its name is kept).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import nbformat

HERE = Path(__file__).resolve().parent
CELL_RUN_METADATA = ("execution", "collapsed", "scrolled", "ExecuteTime")


def strip(nb: nbformat.NotebookNode) -> nbformat.NotebookNode:
    """Strip ``nb`` in place and return it."""
    for cell in nb.cells:
        if cell.cell_type == "code":
            cell.outputs = []
            cell.execution_count = None
        for key in CELL_RUN_METADATA:
            cell.metadata.pop(key, None)
    nb.metadata.pop("widgets", None)
    if "language_info" in nb.metadata:
        nb.metadata["language_info"] = {"name": nb.metadata["language_info"].get("name",
                                                                                  "python")}
    return nb


def _canonical(nb: nbformat.NotebookNode) -> str:
    return json.dumps(nb, sort_keys=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paths", nargs="*", type=Path,
                        help="notebooks (default: every notebooks/*.ipynb)")
    parser.add_argument("--check", action="store_true",
                        help="report unstripped notebooks, change nothing")
    args = parser.parse_args(argv)
    paths = args.paths or sorted(HERE.glob("*.ipynb"))
    dirty = []
    for path in paths:
        nb = nbformat.read(path, as_version=4)
        before = _canonical(nb)
        strip(nb)
        if _canonical(nb) == before:
            continue
        dirty.append(path)
        if not args.check:
            nbformat.write(nb, path)
            print(f"stripped {path}")
    if args.check and dirty:
        for path in dirty:
            print(f"not stripped: {path} (run python notebooks/strip_outputs.py)")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
