"""The layers of bathy_fix: no import cycles, and no import from a lower layer to a higher one.

Every module belongs to one layer (:data:`LAYERS`), and the layers are ranked
(:data:`RANKS`), lowest first:

0. ``base``: the package's version and its domain errors;
1. ``core``: the numerical core (numpy, scipy, ...; no ROS), which the purity test of
   ``test_package.py`` also checks; and, beside it, ``batch``: running many independent tasks
   in process or on Dask (knows nothing of maps or bags; the core knows nothing of Dask);
2. ``interfaces`` and ``plots``: ROS-shaped but ROS-free parameter tables, message <-> array
   conversions and the sensor feed (purity checked as the core's); figures of maps and fixes;
3. ``bag``: rosbag2 reading and writing (rosbags), nothing else;
4. ``replay`` and ``ros``: the applications over a bag (the offline replay, its summary and
   report, which draw with ``plots``) and over ROS (the nodes, which read bags to play them);
5. ``cli``: the command line, which runs the replay, the simulator and the fix-ability maps.

A module may import modules of its own layer and of lower-ranked layers, never those of a
higher rank or of another layer of its own rank: ``plots`` and ``interfaces`` do not know
each other, nor do the replay and the nodes.  The imports are read from the source
(every ``import`` statement, inside functions and ``TYPE_CHECKING`` blocks too: a deferred
import is still a dependency), so a cycle that is only ever taken lazily fails as well.

A new module falls under the layer of the longest name in :data:`LAYERS` that contains it;
one under none fails :func:`test_every_module_has_a_layer` until it is given one.  A new
layer is one entry in each table.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Mapping
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGE = 'bathy_fix'

#: Module (and, below it, its submodules) -> layer; the longest matching name wins.
LAYERS: dict[str, str] = {
    'bathy_fix.errors': 'base',
    'bathy_fix.core': 'core',
    'bathy_fix.batch': 'batch',
    'bathy_fix.interfaces': 'interfaces',
    'bathy_fix.plots': 'plots',
    'bathy_fix.bag': 'bag',
    'bathy_fix.replay': 'replay',
    'bathy_fix.ros': 'ros',
    'bathy_fix.cli': 'cli',
    'bathy_fix.__main__': 'cli',
}
#: The package itself (``bathy_fix/__init__.py``: the version), in this layer alone.
ROOT_LAYER = 'base'

#: Layer -> rank: imports go to a lower rank or stay in their own layer.
RANKS: dict[str, int] = {
    'base': 0,
    'core': 1,
    'batch': 1,
    'interfaces': 2,
    'plots': 2,
    'bag': 3,
    'replay': 4,
    'ros': 4,
    'cli': 5,
}


# ----------------------------------------------------------------------------- the checker
def modules(root: Path, package: str = PACKAGE) -> dict[str, Path]:
    """Dotted module name -> source file of every module of ``package`` under ``root``."""
    out = {}
    for path in sorted((root / package).rglob('*.py')):
        parts = list(path.relative_to(root).with_suffix('').parts)
        if parts[-1] == '__init__':
            parts = parts[:-1]
        out['.'.join(parts)] = path
    return out


def _targets(node: ast.Import | ast.ImportFrom, module: str, is_package: bool,
             known: Mapping[str, Path]) -> set[str]:
    """The modules of ``known`` that one import statement of ``module`` names."""
    if isinstance(node, ast.Import):
        names = [alias.name for alias in node.names]
    else:
        if node.level:
            base = module.split('.') if is_package else module.split('.')[:-1]
            base = base[:len(base) - (node.level - 1)]
            origin = '.'.join(base + ([node.module] if node.module else []))
        else:
            origin = node.module or ''
        # ``from origin import name``: the submodule origin.name if there is one, else origin
        names = [f'{origin}.{a.name}' if f'{origin}.{a.name}' in known else origin
                 for a in node.names]
    out = set()
    for name in names:
        parts = name.split('.')
        while parts and '.'.join(parts) not in known:  # ``import a.b`` of a module a.b.c
            parts.pop()
        if parts:
            out.add('.'.join(parts))
    return out


def import_graph(root: Path, package: str = PACKAGE) -> dict[str, set[str]]:
    """Module -> the package's modules it imports anywhere in its source (not itself)."""
    known = modules(root, package)
    graph = {}
    for module, path in known.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        deps: set[str] = set()
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                deps |= _targets(node, module, path.name == '__init__.py', known)
        deps.discard(module)
        graph[module] = deps
    return graph


def cycles(graph: Mapping[str, Iterable[str]]) -> list[list[str]]:
    """The import cycles of ``graph``: its strongly connected components of more than one
    module (Tarjan's algorithm), each sorted, the list sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def a_cycle(graph: Mapping[str, Iterable[str]], component: list[str]) -> list[str]:
    """One shortest import cycle through the first module of ``component`` (a strongly
    connected component of ``graph``), as ``[m0, m1, ..., m0]``."""
    inside = set(component)
    start = component[0]
    previous: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph.get(v, ())):
                if w == start:
                    path = [v]
                    while path[-1] != start:
                        path.append(previous[path[-1]])
                    return [start] + path[::-1][1:] + [start]
                if w in inside and w not in previous:
                    previous[w] = v
                    nxt.append(w)
        frontier = nxt
    raise ValueError(f"{component} is not a strongly connected component")


def layer_of(module: str, layers: Mapping[str, str] = LAYERS, package: str = PACKAGE,
             root_layer: str = ROOT_LAYER) -> str | None:
    """The layer of ``module`` (None: it has none)."""
    if module == package:
        return root_layer
    matches = [name for name in layers if module == name or module.startswith(name + '.')]
    return layers[max(matches, key=len)] if matches else None


def upward_imports(graph: Mapping[str, Iterable[str]], layer, ranks: Mapping[str, int] = RANKS
                   ) -> list[tuple[str, str, str]]:
    """The imports ``(importer, imported, why)`` that leave the importer's layer for one of
    the same or a higher rank; ``layer`` maps a module to its layer."""
    bad = []
    for a in sorted(graph):
        for b in sorted(graph[a]):
            la, lb = layer(a), layer(b)
            if la is None or lb is None or la == lb:
                continue
            if ranks[lb] >= ranks[la]:
                bad.append((a, b, f'{la} (rank {ranks[la]}) imports {lb} (rank {ranks[lb]})'))
    return bad


# ----------------------------------------------------------------------------- the tree
def test_every_module_has_a_layer():
    unplaced = sorted(m for m in modules(REPO) if layer_of(m) is None)
    assert not unplaced, f'modules without a layer (add them to LAYERS): {unplaced}'
    assert set(LAYERS.values()) | {ROOT_LAYER} <= set(RANKS)


def test_no_import_cycles():
    g = import_graph(REPO)
    found = cycles(g)
    assert not found, 'import cycles (each a group of modules that import each other; one ' \
        'path each):\n' + '\n'.join(f'{len(c)} modules: ' + ' -> '.join(a_cycle(g, c))
                                     for c in found)


def test_no_import_from_a_lower_layer_to_a_higher_one():
    bad = upward_imports(import_graph(REPO), layer_of)
    assert not bad, 'imports against the layers:\n' + '\n'.join(
        f'{a} -> {b}: {why}' for a, b, why in bad)


def test_graph_sees_the_known_imports():
    """The checker reads the tree's imports: module-level, relative and inside functions."""
    g = import_graph(REPO)
    assert 'bathy_fix.core.bathymetry' in g['bathy_fix.core.estimator.fix']
    assert 'bathy_fix.core.likelihood' in g['bathy_fix.core.estimator.problem']  # from .. import
    assert 'bathy_fix.replay' in g['bathy_fix.cli.replay']  # inside run()
    assert 'bathy_fix.interfaces.params.table' in g['bathy_fix.ros.parameters']
    assert 'bathy_fix.cli' in g['bathy_fix.__main__']


# ----------------------------------------------------------------------------- the checker
def _package(root: Path, files: Mapping[str, str]) -> Path:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


def test_checker_finds_cycles_and_upward_imports(tmp_path):
    """A cycle taken only inside a function, and a core module importing the command line."""
    root = _package(tmp_path, {
        'bathy_fix/__init__.py': '',
        'bathy_fix/core/__init__.py': '',
        'bathy_fix/core/a.py': 'from .b import f\n',
        'bathy_fix/core/b.py': 'def f():\n    from . import a\n    return a\n',
        'bathy_fix/core/c.py': 'import bathy_fix.cli.run\n',
        'bathy_fix/cli/__init__.py': 'from ..core import c\n',
        'bathy_fix/cli/run.py': 'from bathy_fix.core.a import f\n',
        'bathy_fix/plots/__init__.py': 'from bathy_fix.ros import node\n',
        'bathy_fix/ros/__init__.py': '',
        'bathy_fix/ros/node.py': 'from ..plots import __doc__\n',
    })
    g = import_graph(root)
    assert g['bathy_fix.core.b'] == {'bathy_fix.core.a'}
    assert g['bathy_fix.core.c'] == {'bathy_fix.cli.run'}
    assert cycles(g) == [['bathy_fix.core.a', 'bathy_fix.core.b'],
                         ['bathy_fix.plots', 'bathy_fix.ros.node']]
    assert a_cycle(g, ['bathy_fix.core.a', 'bathy_fix.core.b']) == [
        'bathy_fix.core.a', 'bathy_fix.core.b', 'bathy_fix.core.a']
    bad = {(a, b) for a, b, _ in upward_imports(g, layer_of)}
    assert bad == {('bathy_fix.core.c', 'bathy_fix.cli.run'),
                   ('bathy_fix.plots', 'bathy_fix.ros.node')}
    # peers of one rank may not import each other either
    peers = upward_imports({'bathy_fix.replay.x': {'bathy_fix.ros.node'},
                            'bathy_fix.plots.y': {'bathy_fix.interfaces.params'}}, layer_of)
    assert [(a, b) for a, b, _ in peers] == [('bathy_fix.plots.y', 'bathy_fix.interfaces.params'),
                                            ('bathy_fix.replay.x', 'bathy_fix.ros.node')]
    # each step of the ladder: core < interfaces < bag < replay, ros < cli
    ladder = {'bathy_fix.core.a': {'bathy_fix.interfaces.feed'},
              'bathy_fix.interfaces.feed': {'bathy_fix.bag.reader'},
              'bathy_fix.bag.reader': {'bathy_fix.replay.run'},
              'bathy_fix.replay.run': {'bathy_fix.cli.replay'},
              'bathy_fix.ros.node': {'bathy_fix.cli'},
              'bathy_fix.cli': {'bathy_fix.replay', 'bathy_fix.ros.node', 'bathy_fix.bag',
                                'bathy_fix.interfaces', 'bathy_fix.plots', 'bathy_fix.core'}}
    assert {a for a, _, _ in upward_imports(ladder, layer_of)} == set(ladder) - {'bathy_fix.cli'}
    assert layer_of('bathy_fix') == 'base' and layer_of('bathy_fix.new_module') is None
