"""The package's structure: imports point down the layers and never in a circle, every
rclpy node lives in ``nodes/``, and a module past about 400 lines says why in its docstring.

The imports are read with :mod:`ast` from the source (module-level and function-level
``import`` statements alike: a lazy import is still a dependency), not by importing.

Layers, bottom to top (a module may import its own layer and the ones below):

0. ``core``: the numerical core, numpy/scipy only (``test_core_isolation`` checks no rclpy);
   and the package root (``__version__``).
1. ``bag`` (rosbag2 MCAP, no rclpy) and the leaf helpers that import nothing of the package:
   ``topics`` (names, types, QoS), ``argtypes`` (argparse types), ``userfiles`` (bounded
   reads of user files), ``domains`` (domain leases).
2. ``params``, ``config``, ``scenario``, ``run_record``: parameters, their mapping onto core
   objects, and the run record both bag writers store.
   ``view``: the rig's 3-D scene from its joint states (no rclpy) and the Foxglove server.
3. ``nodes`` and ``drivers``: every rclpy node.
4. ``graph``: the run of the whole graph.
5. ``analysis``: metrics, figures and records from bags and results.
6. ``bench``: measures everything below (the graph, the analysis, the offline loop).
7. ``cli``: the ``teleop-ndob`` command; nothing imports it.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

PKG = 'teleop_ndob_ros'
ROOT = Path(__file__).resolve().parent.parent / PKG

LAYERS: dict[str, int] = {
    PKG: 0, f'{PKG}.core': 0,
    f'{PKG}.bag': 1, f'{PKG}.topics': 1, f'{PKG}.argtypes': 1, f'{PKG}.userfiles': 1,
    f'{PKG}.domains': 1, f'{PKG}.config_files': 1,
    f'{PKG}.params': 2, f'{PKG}.config': 2, f'{PKG}.scenario': 2, f'{PKG}.run_record': 2,
    f'{PKG}.robot_config': 2,
    f'{PKG}.view': 2,
    f'{PKG}.nodes': 3, f'{PKG}.drivers': 3,
    f'{PKG}.graph': 4,
    f'{PKG}.analysis': 5,
    f'{PKG}.bench': 6,
    f'{PKG}.cli': 7,
}

# Known violations that other slices of the refactor (#8) remove; the merge empties these.
# Each entry: (importer, imported) for an upward import.
ALLOWED_UPWARD: set[tuple[str, str]] = set()
# Each entry: the modules of one known import circle.
ALLOWED_CIRCLES: set[frozenset[str]] = set()

# Modules longer than MAX_LINES whose docstring does not (yet) say why; other slices split
# them or add the sentence. The merge empties this.
MAX_LINES = 400
#: The sentence a long module's docstring contains.
MARKER = f'Longer than {MAX_LINES} lines because'
ALLOWED_LONG: set[str] = set()


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(ROOT.rglob('*.py')):
        rel = path.relative_to(ROOT.parent).with_suffix('')
        parts = list(rel.parts)
        if parts[-1] == '__init__':
            parts.pop()
        out['.'.join(parts)] = path
    return out


MODULES = _modules()


def _resolve(module: str, path: Path, level: int, name: str | None) -> str:
    base = module.split('.') if path.name == '__init__.py' else module.split('.')[:-1]
    if level > 1:
        base = base[:len(base) - (level - 1)]
    return '.'.join(base + ([name] if name else []))


def imports_of(module: str, path: Path) -> Iterator[str]:
    """Every package module that ``module`` imports, anywhere in its source."""
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith(PKG):
                    yield _nearest(alias.name)
        elif isinstance(node, ast.ImportFrom):
            target = (_resolve(module, path, node.level, node.module) if node.level
                      else node.module or '')
            if not target.startswith(PKG):
                continue
            for alias in node.names:
                sub = f'{target}.{alias.name}'
                yield sub if sub in MODULES else _nearest(target)


def _nearest(name: str) -> str:
    while name not in MODULES and '.' in name:
        name = name.rsplit('.', 1)[0]
    return name


def layer_of(module: str) -> int:
    name = module
    while name not in LAYERS:
        assert '.' in name, f'{module}: in no layer; add it to LAYERS and the docstring'
        name = name.rsplit('.', 1)[0]
    return LAYERS[name]


GRAPH: dict[str, set[str]] = {m: set(imports_of(m, p)) - {m} for m, p in MODULES.items()}


def test_every_module_has_a_layer() -> None:
    for m in MODULES:
        layer_of(m)


def test_no_module_imports_from_a_layer_above_its_own() -> None:
    upward = sorted((m, d) for m, deps in GRAPH.items() for d in deps
                    if layer_of(d) > layer_of(m) and (m, d) not in ALLOWED_UPWARD)
    assert not upward, 'upward imports (importer -> imported):\n' + '\n'.join(
        f'  {m} (layer {layer_of(m)}) -> {d} (layer {layer_of(d)})' for m, d in upward)


def test_nothing_imports_the_cli() -> None:
    users = sorted(m for m, deps in GRAPH.items() if not m.startswith(f'{PKG}.cli')
                   and any(d.startswith(f'{PKG}.cli') for d in deps)
                   and not any((m, d) in ALLOWED_UPWARD for d in deps))
    assert not users, users


def _circles() -> list[frozenset[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[frozenset[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(GRAPH.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(frozenset(comp))

    for v in sorted(GRAPH):
        if v not in index:
            visit(v)
    return out


def test_no_import_circle() -> None:
    # A package imports its own modules to re-export them; a module importing a name from
    # its own package's __init__ closes a circle through it, which is reported too.
    circles = [sorted(c) for c in _circles() if c not in ALLOWED_CIRCLES]
    assert not circles, f'import circles: {circles}'


def test_the_layer_walk_sees_known_edges() -> None:
    # The walk itself can fail: these imports exist, at module and at function level.
    assert f'{PKG}.core.bounds' in GRAPH[f'{PKG}.scenario']  # from .core.bounds import ...
    assert f'{PKG}.argtypes' in GRAPH[f'{PKG}.cli.app']  # from .. import argtypes as at
    assert f'{PKG}.cli.run' in GRAPH[f'{PKG}.cli.app']  # from . import (..., run, ...)
    assert f'{PKG}.analysis.metrics' in GRAPH[f'{PKG}.cli.metrics']  # inside cmd_metrics
    assert f'{PKG}.scenario' in GRAPH[f'{PKG}.robot_config']  # inside _load_robot, lazy


def test_a_long_module_says_why() -> None:
    long = []
    for path in MODULES.values():
        rel = str(path.relative_to(ROOT))
        lines = path.read_text().count('\n')
        if lines <= MAX_LINES or rel in ALLOWED_LONG:
            continue
        doc = ast.get_docstring(ast.parse(path.read_text())) or ''
        if MARKER not in ' '.join(doc.split()):
            long.append(f'{rel}: {lines} lines')
    assert not long, (f'modules over {MAX_LINES} lines whose docstring lacks '
                      f'"{MARKER} ...": {long}')


def test_the_allow_lists_hold_only_what_is_still_there() -> None:
    # An entry fixed elsewhere must leave the list, so the list never hides a new case.
    stale_up = sorted(e for e in ALLOWED_UPWARD if e[1] not in GRAPH.get(e[0], set()))
    stale_circles = [sorted(c) for c in ALLOWED_CIRCLES if c not in _circles()]
    stale_long = sorted(r for r in ALLOWED_LONG if not (ROOT / r).exists()
                        or (ROOT / r).read_text().count('\n') <= MAX_LINES)
    assert not (stale_up or stale_circles or stale_long), (stale_up, stale_circles,
                                                           stale_long)


def test_the_cli_imports_each_subcommand_plainly() -> None:
    from teleop_ndob_ros.cli import app

    cli_dir = ROOT / 'cli'
    assert not [p.name for p in cli_dir.glob('*.py') if 'importlib' in p.read_text()]
    helpers = {'__init__', '__main__', 'app', 'errors', 'link', 'options', 'output',
               'startup'}  # link: the network link's flags of simulate and sweep
    commands = {p.stem for p in cli_dir.glob('*.py')} - helpers
    assert {m.__name__.rsplit('.', 1)[1] for m in app.SUBCOMMANDS} == commands
    assert all(callable(getattr(m, 'add_parser', None)) for m in app.SUBCOMMANDS)


#: Node classes outside nodes/ and drivers/; the nodes slice of #8 moves them.
ALLOWED_NODES_ELSEWHERE: set[str] = set()


def _node_modules() -> set[str]:
    """Modules (paths below the package) that define a class deriving from rclpy's Node or
    from another of the package's node classes."""
    found: set[str] = set()
    for path in MODULES.values():
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef):
                bases = {b.id if isinstance(b, ast.Name) else
                         b.attr if isinstance(b, ast.Attribute) else '' for b in node.bases}
                if 'Node' in bases or any(b.endswith('Node') and b != 'Node' for b in bases):
                    found.add(str(path.relative_to(ROOT)))
    return found


def test_every_node_lives_in_nodes() -> None:
    found = _node_modules()
    assert 'nodes/recorder.py' in found  # the walk sees a node where it belongs
    stray = sorted(p for p in found - ALLOWED_NODES_ELSEWHERE
                   if not p.startswith(('nodes/', 'drivers/')))
    assert not stray, f'rclpy nodes outside nodes/: {stray}'
    assert found >= ALLOWED_NODES_ELSEWHERE, 'an allowed entry has moved: drop it'
