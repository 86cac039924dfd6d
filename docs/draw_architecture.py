"""Draw the package's modules and their imports, from the code (docs/architecture.md).

Every module (file) of ``stereotriax`` is read with :mod:`ast`; a subpackage
(``targets``, ``strain``, ``synthetic``, ...) is one box, its private files inside
it. An arrow ``a -> b`` means that module ``a`` imports from ``b``: solid when the
import runs at import time, dashed when it sits in a function (a lazy import, made
only when that function runs). The shared foundations (``vocabulary``, ``errors``,
``_validation``, ``_version``) are imported nearly everywhere; they are drawn in the
bottom row without arrows. Boxes stand in rows by depth: a module sits one row above
the highest module it imports, so every arrow points down unless the imports form a
cycle (then it points up and the script says so).

Run ``python docs/draw_architecture.py [out.svg]``: writes the picture (default
``docs/architecture.svg``) and prints the rows and any cycle. ``docs/conf.py`` runs
it on every build, so the picture cannot go stale.
"""

from __future__ import annotations

import ast
import importlib.util
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: The source tree beside docs/, else (a copy of docs/ elsewhere) the package imported.
PACKAGE = (
    ROOT / "stereotriax"
    if (ROOT / "stereotriax" / "__init__.py").exists()
    else Path(importlib.util.find_spec("stereotriax").origin).parent
)
#: Modules imported nearly everywhere: boxes without arrows, in the bottom row.
FOUNDATIONS = ("vocabulary", "errors", "_validation", "_version")
_SKIP = {"__init__", "__main__"}


def _unit(parts: list[str]) -> str | None:
    """The box of a dotted module path inside the package: its first component."""
    if not parts or parts[0] in _SKIP:
        return None
    return parts[0]


def _resolve(path: Path, node: ast.ImportFrom, package: Path) -> list[list[str]]:
    """Module paths (relative to the package, as lists) that a ``from`` import names."""
    if node.level:  # relative: from . import x, from ..camera import y
        here = list(path.relative_to(package).parts[:-1])
        base = here[: len(here) - (node.level - 1)]
    elif node.module and node.module.split(".")[0] == "stereotriax":
        base = []
        node = ast.ImportFrom(module=".".join(node.module.split(".")[1:]) or None,
                              names=node.names, level=0)  # fmt: skip
    else:
        return []
    if node.module:
        return [base + node.module.split(".")]
    return [[*base, alias.name] for alias in node.names]  # from stereotriax import io, plot


def _imports(path: Path, package: Path) -> list[tuple[list[str], bool]]:
    """(module path, lazy) of every import of ``stereotriax`` in one file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out = []

    def visit(node, lazy):
        for child in ast.iter_child_nodes(node):
            inner = lazy or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef)
            if isinstance(child, ast.Import):
                for alias in child.names:
                    parts = alias.name.split(".")
                    if parts[0] == "stereotriax" and len(parts) > 1:
                        out.append((parts[1:], lazy))
            elif isinstance(child, ast.ImportFrom):
                out.extend((m, lazy) for m in _resolve(path, child, package))
            visit(child, inner)

    visit(tree, False)
    return out


def module_graph(package: Path = PACKAGE):
    """The boxes and arrows of the package.

    Returns
    -------
    units : dict
        Box name -> sorted list of the files in it (paths relative to ``package``).
    edges : dict
        ``(importer, imported)`` -> True when every such import is lazy (in a
        function), False when one runs at import time. Imports within a box and of
        the :data:`FOUNDATIONS` are left out.
    """
    units: dict[str, list[str]] = defaultdict(list)
    edges: dict[tuple[str, str], bool] = {}
    for path in sorted(package.rglob("*.py")):
        rel = path.relative_to(package).with_suffix("").parts
        if "__pycache__" in rel:
            continue
        src = _unit(list(rel)) if rel[0] not in _SKIP else None
        if src is None:
            continue
        units[src].append(str(path.relative_to(package)))
        for parts, lazy in _imports(path, package):
            dst = _unit(parts)
            if dst is None or dst == src or dst in FOUNDATIONS or src in FOUNDATIONS:
                continue
            edges[(src, dst)] = edges.get((src, dst), True) and lazy
    units = {k: sorted(v) for k, v in sorted(units.items())}
    return units, {e: edges[e] for e in sorted(edges) if e[1] in units}


def rows(units, edges) -> tuple[list[list[str]], list[list[str]]]:
    """Boxes by depth (row 0 at the bottom) and the cycles found, if any."""
    deps = defaultdict(set)
    for a, b in edges:
        deps[a].add(b)
    depth: dict[str, int] = {}
    cycles: list[list[str]] = []

    def walk(name, stack):
        if name in depth:
            return depth[name]
        if name in stack:
            cycles.append([*stack[stack.index(name) :], name])
            return 0
        d = 1 + max((walk(b, [*stack, name]) for b in deps[name]), default=0)
        depth[name] = d
        return d

    for name in units:
        if name in FOUNDATIONS:
            depth[name] = 0
    for name in units:
        walk(name, [])
    out = [[] for _ in range(max(depth.values()) + 1)]
    for name in units:
        out[depth[name]].append(name)
    return [sorted(r) for r in out if r], cycles


_STEP = 1.42  # horizontal distance between box centres in the widest row


def _place(layers, edges, sweeps: int = 6) -> dict[str, tuple[float, float]]:
    """Box centres: rows by depth, each row ordered to shorten its arrows (barycentres)."""
    width = _STEP * max(len(r) for r in layers)
    nbrs = defaultdict(set)
    for a, b in edges:
        nbrs[a].add(b)
        nbrs[b].add(a)
    order = [list(r) for r in layers]

    def positions():
        return {
            name: ((i + 0.5) * width / len(row), 1.6 * y)
            for y, row in enumerate(order)
            for i, name in enumerate(row)
        }

    for _ in range(sweeps):
        pos = positions()
        for row in order:
            mean = {
                n: sum(pos[m][0] for m in nbrs[n]) / len(nbrs[n]) if nbrs[n] else pos[n][0]
                for n in row
            }
            row.sort(key=lambda n: (mean[n], n))
    return positions()


def draw(out: Path, package: Path = PACKAGE) -> Path:
    """Write the picture (SVG, text kept as text) to ``out``; returns ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

    units, edges = module_graph(package)
    layers, cycles = rows(units, edges)
    pos = _place(layers, edges)
    width = _STEP * max(len(r) for r in layers)
    with plt.rc_context({"svg.fonttype": "none", "font.size": 9}):
        fig, ax = plt.subplots(figsize=(1.1 * width + 1, 1.05 * len(layers) + 1))
        w, h = 1.28, 0.5
        sources = sorted({a for a, _ in edges})
        palette = plt.get_cmap("tab10")
        colour = {a: palette(i % 10) for i, a in enumerate(sources)}  # follow one importer
        for (a, b), lazy in edges.items():
            (xa, ya), (xb, yb) = pos[a], pos[b]
            ax.add_patch(
                FancyArrowPatch(
                    (xa, ya - h / 2),
                    (xb, yb + h / 2),
                    arrowstyle="-|>",
                    mutation_scale=8,
                    lw=0.6 if lazy else 0.9,
                    ls="--" if lazy else "-",
                    color=colour[a],
                    alpha=0.7 if lazy else 0.95,
                    connectionstyle="arc3,rad=0.08",
                    shrinkA=0,
                    shrinkB=0,
                )
            )
        for name, (x, y) in pos.items():
            files = units[name]
            package_box = len(files) > 1
            ax.add_patch(
                FancyBboxPatch(
                    (x - w / 2, y - h / 2),
                    w,
                    h,
                    boxstyle="round,pad=0.02",
                    fc="#dfe9f5" if package_box else ("#f2f2f2" if name[0] == "_" else "white"),
                    ec="0.2",
                    lw=0.8,
                    zorder=3,
                )
            )
            label = f"{name}/" if package_box else name
            ax.text(x, y, label, ha="center", va="center", zorder=4)
        ax.set_xlim(-0.2, width + 0.2)
        ax.set_ylim(-0.6, 1.6 * (len(layers) - 1) + 0.6)
        ax.set_axis_off()
        ax.set_title(
            "stereotriax: modules (boxes; blue: subpackages) and imports (arrows, one colour "
            "per importing module: solid at import time, dashed in a function).\nArrows "
            "pass behind the boxes they cross. Bottom row: vocabulary, errors, "
            "_validation, _version, imported nearly everywhere (no arrows drawn).",
            fontsize=9,
            loc="left",
        )
        if cycles:
            ax.text(0, -0.55, "cycles: " + "; ".join(" -> ".join(c) for c in cycles), color="r")
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, bbox_inches="tight")
        plt.close(fig)
    return out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    out = Path(argv[0]) if argv else Path(__file__).resolve().parent / "architecture.svg"
    units, edges = module_graph()
    layers, cycles = rows(units, edges)
    for y, row in reversed(list(enumerate(layers))):
        print(f"row {y}: {', '.join(row)}")
    for (a, b), lazy in edges.items():
        print(f"  {a} -> {b}{' (lazy)' if lazy else ''}")
    print("cycles:", cycles or "none")
    print("written:", draw(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
