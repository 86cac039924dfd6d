"""docs/draw_architecture.py: the picture of the modules and imports, drawn from the code."""

import importlib.util
import itertools
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "stereotriax"


@pytest.fixture(scope="module")
def arch():
    spec = importlib.util.spec_from_file_location(
        "draw_architecture", ROOT / "docs" / "draw_architecture.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules["draw_architecture"] = module
    spec.loader.exec_module(module)
    yield module
    sys.modules.pop("draw_architecture", None)


def _units():
    """Every box the picture must show: each top-level module or subpackage, by file."""
    out = set()
    for path in PACKAGE.rglob("*.py"):
        first = path.relative_to(PACKAGE).parts[0].removesuffix(".py")
        if first not in {"__init__", "__main__"}:
            out.add(first)
    return out


def test_the_picture_shows_every_module(arch, tmp_path):
    out = arch.draw(tmp_path / "architecture.svg")
    svg = out.read_text(encoding="utf-8")
    labels = set(re.findall(r"<text[^>]*>([^<]+)</text>", svg))
    labels |= {lab.removesuffix("/") for lab in labels}  # subpackages end with "/"
    missing = sorted(_units() - labels)
    assert not missing, missing
    assert svg.count("<text") >= len(_units())


def test_every_arrow_is_an_import_in_the_source(arch):
    """Each edge is found again by a plain text search of the importer's files."""
    units, edges = arch.module_graph()
    assert set(units) == _units()
    for (a, b), _lazy in edges.items():
        text = "\n".join((PACKAGE / f).read_text(encoding="utf-8") for f in units[a])
        pattern = (
            rf"stereotriax\.{b}\b|from stereotriax import [^\n]*\b{b}\b|"
            rf"from \.+{b}\b|from \.\. import [^\n]*\b{b}\b"
        )
        assert re.search(pattern, text), (a, b)
    # a few facts of the pipeline, in both kinds of arrow
    assert edges[("rig", "tracking")] is False
    assert edges[("tracking", "subpixel")] is False
    assert edges[("config", "rig")] is True  # lazy: `import stereotriax.config` stays light
    assert ("camera", "rig") not in edges


def test_no_import_cycle_runs_at_import_time(arch):
    """Modules that import each other do so only inside functions (dashed arrows)."""
    units, edges = arch.module_graph()
    layers, cycles = arch.rows(units, edges)
    assert sum(len(r) for r in layers) == len(units)
    for cycle in cycles:
        steps = list(itertools.pairwise(cycle))
        assert any(edges[s] for s in steps), cycle
    # the core chain flows one way: no module imports one above it
    chain = ["camera", "triangulate", "tracking", "rig", "config", "cli"]
    rank = {name: i for i, name in enumerate(chain)}
    upward = [(a, b) for a, b in edges if a in rank and b in rank and rank[a] < rank[b]]
    assert not upward


def test_the_architecture_page_names_every_module():
    page = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    named = set(re.findall(r"`([\w.]+)/?`", page))
    missing = sorted(_units() - named)
    assert not missing, missing
