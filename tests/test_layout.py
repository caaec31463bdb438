"""The architecture's layering, read from the code: every module of ``uavarm`` and ``planners``
has a layer, imports only its own layer and the layers below (function-level imports
included), and the import graph has no circle; ``planners`` never imports ``uavarm``.

The layers, bottom to top (``../shared/DESIGN.md`` describes them):

================  ===========================================================================
layer             modules
================  ===========================================================================
foundation        errors, input and output helpers, input-size caps, portable math
planners          the base planning package (imports nothing of ``uavarm``)
model             URDFs, targets, metrics, the robot, its variants, the feasible region,
                  disturbances and the named conditions
io                plots and drawing primitives, the output files
studies           the study runner, its inputs, families of variants
task              the scenario file and its plan
control           the arm controllers, the MPC, the learners, the allocation, the DQN agent
plant             the pose filter, the closed-loop plant, the plan cache
assembly          uavarm.loop: scenario, robot, base and condition into a plant's parts
envs              the Gymnasium environment
agents            the agents' training
experiments       track, instability, compare
presentation      animation, the viewer, the report
cli               the command line and its reference pages
================  ===========================================================================
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("foundation", ("uavarm", "uavarm.errors", "uavarm._io", "uavarm.limits",
                    "uavarm.portable", "planners.errors")),
    ("planners", ("planners", "planners.*")),
    ("model", ("uavarm.urdf_tree", "uavarm.urdf_gen", "uavarm.targets", "uavarm.metrics",
               "uavarm.model", "uavarm.robots", "uavarm.feasible", "uavarm.disturbance")),
    ("io", ("uavarm.plots", "uavarm.drawing", "uavarm.artifacts")),
    ("studies", ("uavarm.studies", "uavarm.studies.*")),
    ("task", ("uavarm.scenario", "uavarm.planning")),
    ("control", ("uavarm.control", "uavarm.control.*")),
    ("plant", ("uavarm.estimation", "uavarm.sim", "uavarm.plan_cache")),
    ("assembly", ("uavarm.loop",)),
    ("envs", ("uavarm.envs", "uavarm.envs.*")),
    ("agents", ("uavarm.agents", "uavarm.agents.*")),
    ("experiments", ("uavarm.experiments",)),
    ("presentation", ("uavarm.animate", "uavarm.view", "uavarm.report")),
    ("cli", ("uavarm.cli", "uavarm.reference")),
)


def modules(root: Path) -> dict[str, Path]:
    """Dotted module names of every ``.py`` under ``root/uavarm`` and ``root/planners``."""
    out = {}
    for package in ("uavarm", "planners"):
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = path
    return out


def imports(root: Path) -> dict[str, set[str]]:
    """Each module's imports of other modules of the tree, wherever in the module they stand
    (function-level ones included; ``if TYPE_CHECKING:`` blocks left out, as they never run)."""
    mods = modules(root)

    def resolve(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    for name, path in mods.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        skip = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If)
                and ast.unparse(node.test) in ("TYPE_CHECKING", "typing.TYPE_CHECKING")
                for n in ast.walk(node)}
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        found: set[str] = set()
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(up + ([base] if base else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base
                           for a in node.names]
            else:
                continue
            found |= {r for t in targets if (r := resolve(t)) and r != name}
        graph[name] = found
    return graph


def layer_of(name: str) -> int | None:
    for k, (_, members) in enumerate(LAYERS):
        for m in members:
            if name == m or (m.endswith(".*") and name.startswith(m[:-1])):
                return k
    return None


def violations(root: Path) -> list[str]:
    """Every break of the rules, one line each: a module with no layer, an import of a higher
    layer, ``planners`` importing ``uavarm``, and each circle of the import graph."""
    graph = imports(root)
    out = [f"{m}: no layer (add it to LAYERS)" for m in graph if layer_of(m) is None]
    for m, deps in sorted(graph.items()):
        for d in sorted(deps):
            lm, ld = layer_of(m), layer_of(d)
            if m.split(".")[0] == "planners" and d.split(".")[0] == "uavarm":
                out.append(f"{m} imports {d}: planners never imports uavarm")
            elif lm is not None and ld is not None and ld > lm:
                out.append(f"{m} ({LAYERS[lm][0]}) imports {d} ({LAYERS[ld][0]}): upward")
    out += [f"circle: {' -> '.join(c)}" for c in circles(graph)]
    return out


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One circle through each strongly connected group of two or more modules."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    groups: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's algorithm
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return [g + [g[0]] for g in groups]


def test_the_tree_keeps_its_layers_and_has_no_circle():
    assert violations(ROOT) == []


def test_planners_does_not_import_uavarm():
    assert not [(m, d) for m, deps in imports(ROOT).items() if m.startswith("planners")
                for d in deps if d.startswith("uavarm")]


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return tmp_path


@pytest.mark.parametrize("files, expected", [
    # the model imports the experiments inside a function: upward
    ({"uavarm/model.py": "def f():\n    from uavarm.experiments import x\n",
      "uavarm/experiments.py": ""},
     ["uavarm.model (model) imports uavarm.experiments (experiments): upward"]),
    # two modules of one layer that import each other
    ({"uavarm/control/a.py": "from uavarm.control import b\n",
      "uavarm/control/b.py": "from . import a\n", "uavarm/control/__init__.py": ""},
     ["circle: uavarm.control.a -> uavarm.control.b -> uavarm.control.a"]),
    ({"planners/x.py": "import uavarm.errors\n", "uavarm/errors.py": ""},
     ["planners.x imports uavarm.errors: planners never imports uavarm"]),
    ({"uavarm/newthing.py": ""}, ["uavarm.newthing: no layer (add it to LAYERS)"]),
    # a type-only import never runs: not an edge
    ({"uavarm/model.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                         "    from uavarm.experiments import x\n",
      "uavarm/experiments.py": ""}, []),
])
def test_a_planted_break_is_found(tmp_path, files, expected):
    (tmp_path / "uavarm").mkdir()
    (tmp_path / "planners").mkdir()
    assert violations(_tree(tmp_path, files)) == expected
