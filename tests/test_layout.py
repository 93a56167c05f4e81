"""The package's layers: every import inside ``mjx_walker`` points down the layer order (config, model,
analysis, engine, io, experiments, cli), the module graph has no cycle, and the public API and the
flat layout's module names keep resolving."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "mjx_walker"
LAYERS = ("config", "model", "analysis", "engine", "io", "experiments", "cli")


def _module_name(path: Path) -> str:
    return ".".join(("mjx_walker",) + path.relative_to(PKG).with_suffix("").parts).removesuffix(".__init__")


def _is_module(dotted: str) -> bool:
    rel = Path(*dotted.split(".")[1:])
    return (PKG / rel).with_suffix(".py").is_file() or (PKG / rel / "__init__.py").is_file()


def _graph() -> dict[str, set[str]]:
    """Module -> the package modules it imports (anywhere in it, function bodies included)."""
    graph = {}
    for path in PKG.rglob("*.py"):
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                assert node.level == 0, f"{path}: relative import (use absolute mjx_walker.* imports)"
                if node.module and node.module.startswith("mjx_walker"):
                    for a in node.names:
                        sub = f"{node.module}.{a.name}"
                        deps.add(sub if _is_module(sub) else node.module)
            elif isinstance(node, ast.Import):
                deps |= {a.name for a in node.names if a.name.startswith("mjx_walker")}
        graph[_module_name(path)] = deps - {"mjx_walker"}  # the top package: __version__ and the API only
    return graph


def _layer(mod: str) -> str | None:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in LAYERS else None


def test_imports_point_down_the_layers():
    up = [(m, d) for m, deps in _graph().items() for d in deps
          if _layer(m) and _layer(d) and LAYERS.index(_layer(d)) > LAYERS.index(_layer(m))]
    assert up == []


def test_the_module_graph_has_no_cycle():
    graph = _graph()
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                pytest.fail("import cycle: " + " -> ".join(path[path.index(d):] + [d]))
            if d in graph and not state.get(d):
                visit(d, path + [d])
        state[m] = 2

    for m in sorted(graph):
        if not state.get(m):
            visit(m, [m])
    assert len(graph) > 30  # every module was seen


def test_the_public_api_and_the_old_module_names_resolve():
    import mjx_walker

    for name in mjx_walker.__all__:
        assert getattr(mjx_walker, name) is not None
    for old, new in mjx_walker._MOVED.items():
        assert getattr(mjx_walker, old) is importlib.import_module(f"mjx_walker.{new}")
    with pytest.raises(AttributeError, match="no attribute 'nonesuch'"):
        mjx_walker.nonesuch  # noqa: B018


def test_the_flat_layouts_import_paths_give_the_modules_where_they_live():
    import mjx_walker.sweep as old_sweep
    from mjx_walker.step import step as old_step

    from mjx_walker.experiments import sweep
    from mjx_walker.model.step import step

    assert old_sweep is sweep and old_step is step
    assert sweep.__spec__.name == "mjx_walker.experiments.sweep"  # the module keeps its own spec
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("mjx_walker.nonesuch")
