"""The import graph follows the data flow (scripts/import_graph.py): no cycles, no import
against body -> io/scene -> mocap -> priors -> fit -> physics -> report -> retarget -> app,
and synth a leaf only the app layer imports."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _graph_module():
    spec = importlib.util.spec_from_file_location("import_graph", REPO / "scripts" / "import_graph.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["import_graph"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_no_import_cycles() -> None:
    g = _graph_module()
    assert g.strongly_connected(g.build()) == []


def test_no_import_against_the_flow() -> None:
    g = _graph_module()
    assert g.violations(g.build()) == []


def test_only_app_imports_synth() -> None:
    g = _graph_module()
    importers = {g.part_of(src) for src, deps in g.build().items() for d in deps if g.part_of(d) == "synth"}
    assert importers <= {"app", "synth"}


def test_every_package_has_a_layer() -> None:
    g = _graph_module()
    parts = {g.part_of(m) for m in g.build()} - {"__init__"}
    assert parts <= set(g.LAYERS), sorted(parts - set(g.LAYERS))


def test_checker_flags_a_violation_and_a_cycle() -> None:
    """The checker itself on known answers: a backward import and a two-module cycle."""
    g = _graph_module()
    graph = {"lemo_phys.body.a": {"lemo_phys.fit.b"}, "lemo_phys.fit.b": {"lemo_phys.body.a"}, "lemo_phys.fit.c": {"lemo_phys.synth.d"}}
    assert g.strongly_connected(graph) == [["lemo_phys.body.a", "lemo_phys.fit.b"]]
    bad = g.violations(graph)
    assert any("body" in b and "fit" in b for b in bad) and any("synth is a leaf" in b for b in bad)
