"""The documentation names what exists: every dotted ``wmrjax.…`` path in README.md and
the docs that describe the present (not docs/performance.md, a record of what was
measured, which names earlier code as it was) resolves, and docs/api.md lists the whole
curated top-level surface."""

import importlib
import re
from pathlib import Path

import pytest

import wmrjax
from wmrjax._moved import MOVED

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted(p for p in (ROOT / "docs").glob("*.md")
                                     if p.name != "performance.md")]
PATH = re.compile(r"(?<![\w/.])wmrjax(?:\.[A-Za-z_][A-Za-z0-9_]*)+")


def _resolves(dotted: str) -> bool:
    """``dotted`` names a module or an attribute of one (not by a deprecated path)."""
    if any(dotted == old or dotted.startswith(old + ".") for old in MOVED):
        return False
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        try:
            for attr in parts[cut:]:
                obj = getattr(obj, attr)
        except AttributeError:
            return False
        return True
    return False


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_dotted_path_in_the_docs_resolves(doc):
    text = doc.read_text()
    if doc.name == "api.md":  # the one place that names the deprecated paths, on purpose
        text = text.split("## Old import paths")[0]
    missing = sorted({m.rstrip(".") for m in PATH.findall(text)
                      if not _resolves(m.rstrip("."))})
    assert not missing, f"{doc.name} names what does not exist: {missing}"


def test_api_md_lists_the_curated_surface():
    text = (ROOT / "docs" / "api.md").read_text()
    missing = [n for n in wmrjax.__all__ if n != "__version__" and f"`{n}" not in text]
    assert not missing, missing
