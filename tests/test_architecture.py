"""The house: no import circle, the import-layer contracts, the type check (docs/architecture.md).

The graph is grimp's (import-linter's), read from the source without importing it; the
``if TYPE_CHECKING:`` imports of the lazy namespaces are left out (they never run).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import grimp
import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _graph() -> grimp.ImportGraph:
    return grimp.build_graph("ehakit", exclude_type_checking_imports=True, cache_dir=None)


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = 0
    for root in sorted(edges):
        if root in index:
            continue
        work = [(root, iter(sorted(edges[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(edges.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    top = stack.pop()
                    on_stack.discard(top)
                    component.append(top)
                    if top == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def _module_edges(graph: grimp.ImportGraph, skip: set[tuple[str, str]]) -> dict[str, set[str]]:
    return {
        m: {t for t in graph.find_modules_directly_imported_by(m) if (m, t) not in skip}
        for m in graph.modules
    }


def test_cycle_finder_finds_a_circle():
    """The check below can fail: a -> b -> c -> a is one circle, d alone is none."""
    edges = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set()}
    assert _cycles(edges) == [["a", "b", "c"]]


def test_no_module_import_circle():
    """No module imports itself through others (file by file, across the whole package;
    the last one, sim/preflight -> analysis/boundary_layer -> analysis/envelope ->
    sim/run, went when the ESMO's stability limits moved into the observer)."""
    assert _cycles(_module_edges(_graph(), set())) == []


def _is_cli(module: str) -> bool:
    last = module.rsplit(".", 1)[-1]
    return module in ("ehakit.cli", "ehakit.cli_common", "ehakit.overrides") or last in (
        "cli",
        "__main__",
    )


def test_only_command_modules_import_command_modules():
    """Nothing below the CLI imports the CLI: cli.py, cli_common, overrides, */cli.py."""
    graph = _graph()
    commands = {m for m in graph.modules if _is_cli(m)}
    offenders = {
        m: sorted(graph.find_modules_directly_imported_by(m) & commands)
        for m in sorted(graph.modules - commands)
    }
    assert {m: t for m, t in offenders.items() if t} == {}


def test_import_layer_contracts_hold():
    """`lint-imports` with the contracts in pyproject.toml ([tool.importlinter])."""
    done = subprocess.run(
        [str(BIN / "lint-imports"), "--no-cache"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
    assert "0 broken" in done.stdout


@pytest.mark.skipif(shutil.which("mypy", path=str(BIN)) is None, reason="mypy not installed")
def test_public_api_type_checks():
    """mypy over the public API's modules and tests/typing/public_api.py ([tool.mypy])."""
    done = subprocess.run(
        [str(BIN / "mypy")], cwd=ROOT, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stdout[-4000:]


def test_realtime_is_a_deprecated_alias_of_runtime():
    """``ehakit.realtime`` still imports (users may depend on it), with a warning."""
    import importlib

    import ehakit.runtime as runtime

    sys.modules.pop("ehakit.realtime", None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        realtime = importlib.import_module("ehakit.realtime")
    assert any(issubclass(w.category, DeprecationWarning) for w in caught)
    assert realtime.run_loop is runtime.run_loop
    assert realtime.SimulatedHardware is runtime.SimulatedHardware
