"""Draw and check the import graph of ``lemo_phys``.

Every ``import`` statement counts, at module level or inside a function (a deferred
import is still a dependency). Prints, and with ``--check`` exits 1 on:

- cycles between modules (strongly connected components of more than one module);
- imports against the data flow: a package importing one of a later layer
  (``LAYERS`` below; ``synth`` is a leaf only the app layer imports);
- with ``--svg FILE``: draws the graph of the packages (one box a package, placed by
  layer from left to right; an arrow is "imports", labelled with the number of imports).

Usage::

    python scripts/import_graph.py [--check] [--svg docs/img/architecture.svg]
"""

from __future__ import annotations

import argparse
import ast
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "lemo_phys"

#: Layer of each top-level part of the package; an import may only go to the same or a
#: lower layer. ``synth`` is a leaf: only ``app`` may import it.
LAYERS: dict[str, int] = {
    "errors": 0,
    "paths": 0,
    "utils": 0,
    "body": 1,
    "io": 2,
    "scene": 2,
    "mocap": 3,
    "prepare": 3,
    "priors": 4,
    "fit": 5,
    "physics": 6,
    "report": 7,
    "retarget": 8,
    "synth": 9,
    "app": 10,
}
LEAVES = {"synth": {"app"}}


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_of(path: Path, modules: set[str]) -> set[str]:
    """Internal modules imported anywhere in ``path``."""
    name = module_name(path)
    is_pkg = path.name == "__init__.py"
    base = name if is_pkg else name.rsplit(".", 1)[0]
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = base.split(".")
                anchor = anchor[: len(anchor) - (node.level - 1)]
                mod = ".".join(anchor + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = [mod] + [f"{mod}.{a.name}" for a in node.names]
        for t in targets:
            if not t.startswith(PACKAGE):
                continue
            # the longest prefix that is a module of ours
            parts = t.split(".")
            while parts and ".".join(parts) not in modules:
                parts.pop()
            if parts:
                target = ".".join(parts)
                if target != name:
                    found.add(target)
    return found


def part_of(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10000)
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def build() -> dict[str, set[str]]:
    files = sorted((ROOT / PACKAGE).rglob("*.py"))
    modules = {module_name(f) for f in files}
    # a package's __init__ importing its own submodules is not a dependency edge
    graph: dict[str, set[str]] = {}
    for f in files:
        m = module_name(f)
        deps = imports_of(f, modules)
        if f.name == "__init__.py":
            deps = {d for d in deps if not d.startswith(m + ".")}
        graph[m] = deps
    return graph


def violations(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for src, deps in sorted(graph.items()):
        a = part_of(src)
        if a == "__init__":
            continue
        for dst in sorted(deps):
            b = part_of(dst)
            if b == "__init__" or a == b:
                continue
            if a not in LAYERS or b not in LAYERS:
                bad.append(f"{src} -> {dst}: part {a if a not in LAYERS else b!r} has no layer")
                continue
            if b in LEAVES and a not in LEAVES[b]:
                bad.append(f"{src} -> {dst}: {b} is a leaf only {sorted(LEAVES[b])} may import")
            elif LAYERS[b] > LAYERS[a] and b not in LEAVES:
                bad.append(f"{src} -> {dst}: {a} (layer {LAYERS[a]}) imports later {b} (layer {LAYERS[b]})")
    return bad


def package_edges(graph: dict[str, set[str]]) -> dict[tuple[str, str], int]:
    """Number of module imports from one package to another."""
    edges: dict[tuple[str, str], int] = defaultdict(int)
    for src, deps in graph.items():
        for dst in deps:
            a, b = part_of(src), part_of(dst)
            if a != b and "__init__" not in (a, b):
                edges[(a, b)] += 1
    return dict(edges)


def draw_svg(graph: dict[str, set[str]]) -> str:
    """The package graph as SVG: columns are layers (data flows left to right)."""
    parts = sorted({part_of(m) for m in graph} - {"__init__"}, key=lambda p: (LAYERS.get(p, 99), p))
    columns: dict[int, list[str]] = defaultdict(list)
    for p in parts:
        columns[LAYERS.get(p, 99)].append(p)
    col_x = {layer: 30 + i * 120 for i, layer in enumerate(sorted(columns))}
    w, h, gap = 90, 34, 70
    top = 260  # room above the boxes for the arcs
    pos = {}
    for layer, names in columns.items():
        for j, name in enumerate(names):
            pos[name] = (col_x[layer], top + j * gap)
    width = max(x for x, _ in pos.values()) + w + 30
    height = max(y for _, y in pos.values()) + h + 40
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" font-family="sans-serif" font-size="12">',
           '<defs><marker id="a" viewBox="0 0 10 10" refX="10" refY="5" markerWidth="6" markerHeight="6" orient="auto">'
           '<path d="M0,0 L10,5 L0,10 z" fill="#777"/></marker></defs>',
           f'<text x="10" y="20" font-size="13">lemo_phys packages: an arrow A -> B means A imports B (number of imports); '
           f'layers left to right; synth is a leaf only app imports; '
           f'imports of errors, paths and utils (everyone may) not drawn</text>']
    for (a, b), n in sorted(package_edges(graph).items()):
        if a not in pos or b not in pos or LAYERS.get(b) == 0:  # the foundation (errors, paths, utils): every package
            continue
        (xa, ya), (xb, yb) = pos[a], pos[b]
        x1, y1 = xa, ya + h / 2
        x2, y2 = xb + w, yb + h / 2
        if LAYERS.get(a) == LAYERS.get(b):
            x1, x2 = xa + w / 2, xb + w / 2
            y1, y2 = (ya + h, yb) if ya < yb else (ya, yb + h)
        span = abs(x1 - x2)
        lift = 0.0 if span < 200 else min(0.18 * span, 0.45 * top)  # long arrows arc over the boxes between
        cy1, cy2 = y1 - lift, y2 - lift
        out.append(f'<path d="M{x1:.0f},{y1:.0f} C{x1 - span / 3:.0f},{cy1:.0f} {x2 + span / 3:.0f},{cy2:.0f} {x2:.0f},{y2:.0f}" '
                   f'fill="none" stroke="#999" stroke-opacity="0.7" stroke-width="{1 + min(n, 30) / 10:.1f}" marker-end="url(#a)"/>')
        out.append(f'<text x="{(x1 + x2) / 2:.0f}" y="{(y1 + y2) / 2 - 0.75 * lift:.0f}" fill="#555" font-size="9">{n}</text>')
    for name, (x, y) in pos.items():
        fill = "#fde9c9" if name in LEAVES else ("#dbe8f6" if name != "app" else "#e3f2dc")
        out.append(f'<rect x="{x}" y="{y}" width="{w}" height="{h}" rx="5" fill="{fill}" stroke="#446"/>')
        out.append(f'<text x="{x + w / 2}" y="{y + h / 2 + 4}" text-anchor="middle">{name}</text>')
    out.append("</svg>")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--check", action="store_true", help="exit 1 on a cycle or a layering violation")
    p.add_argument("--svg", type=Path, help="draw the package graph (SVG) here")
    args = p.parse_args(argv)
    graph = build()
    cycles = strongly_connected(graph)
    bad = violations(graph)
    n_edges = sum(len(v) for v in graph.values())
    print(f"{len(graph)} modules, {n_edges} internal imports")
    for c in cycles:
        print("cycle: " + " <-> ".join(c))
    for b in bad:
        print("against the flow: " + b)
    if args.svg:
        args.svg.write_text(draw_svg(graph), encoding="utf-8")
    if args.check and (cycles or bad):
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
