"""Count what the layout rules in ARCHITECTURE.md forbid, from the source alone.

    python bench/layout.py          # print the counts and each offending place
    python bench/layout.py --json   # the counts as JSON

Counted, over ``planner``, ``service`` and ``schemas`` (every import, function-level and
``TYPE_CHECKING`` ones included):

- private names used across modules: ``from a.b import _x``, and ``obj._x`` where
  ``_x`` is defined in another project module (``self._x`` and ``cls._x`` are the
  module's own business);
- import cycles between modules (strongly connected components of the import graph);
- files over 600 lines;
- modules at ``service/``'s top;
- modules outside ``service/api`` that import FastAPI or Starlette.
"""

from __future__ import annotations

import argparse
import ast
import json
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("planner", "service", "schemas")
MAX_LINES = 600
# attribute names with a leading underscore that belong to the standard library's own
# public protocols (namedtuple, sys, os), not to this project
_STDLIB_PRIVATE = {"_replace", "_asdict", "_fields", "_exit", "_getframe", "_make",
                   "_field_defaults", "_name_", "_value_", "_missing_", "_generate_next_value_"}


def _modules() -> dict[str, Path]:
    found: dict[str, Path] = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join(parts)] = path
    return found


def _resolve(module: str, is_pkg: bool, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".")
    if not is_pkg:
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _target(name: str, modules: dict[str, Path]) -> str | None:
    while name:
        if name in modules:
            return name
        name = name.rpartition(".")[0]
    return None


def analyse() -> dict[str, object]:
    modules = _modules()
    graph: dict[str, set[str]] = defaultdict(set)
    private_imports: list[str] = []
    defined_private: dict[str, set[str]] = defaultdict(set)
    attr_uses: list[tuple[str, str, int]] = []
    web: list[str] = []
    long_files: list[str] = []
    for mod, path in modules.items():
        text = path.read_text()
        n_lines = text.count("\n")
        if n_lines > MAX_LINES:
            long_files.append(f"{path.relative_to(ROOT)} ({n_lines} lines)")
        tree = ast.parse(text)
        is_pkg = path.name == "__init__.py"
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                src = _resolve(mod, is_pkg, node)
                if src.split(".")[0] in ("fastapi", "starlette", "fastapi_offline"):
                    web.append(mod)
                tgt = _target(src, modules)
                if tgt is None:
                    continue
                for alias in node.names:
                    sub = f"{src}.{alias.name}"
                    if sub in modules:
                        graph[mod].add(sub)
                    elif tgt != mod:
                        graph[mod].add(tgt)
                    if (alias.name.startswith("_") and not alias.name.startswith("__")
                            and tgt != mod):
                        private_imports.append(
                            f"{path.relative_to(ROOT)}:{node.lineno} {alias.name} from {src}")
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.split(".")[0] in ("fastapi", "starlette", "fastapi_offline"):
                        web.append(mod)
                    tgt = _target(alias.name, modules)
                    if tgt is not None and tgt != mod:
                        graph[mod].add(tgt)
            elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                if node.name.startswith("_") and not node.name.startswith("__"):
                    defined_private[node.name].add(mod)
            elif isinstance(node, ast.Attribute):
                if (node.attr.startswith("_") and not node.attr.startswith("__")
                        and node.attr not in _STDLIB_PRIVATE):
                    owner = node.value
                    if isinstance(owner, ast.Name) and owner.id in ("self", "cls"):
                        if isinstance(node.ctx, ast.Store):
                            defined_private[node.attr].add(mod)
                        continue
                    attr_uses.append((mod, node.attr, node.lineno))
            elif isinstance(node, ast.Assign | ast.AnnAssign):
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                for t in targets:
                    if isinstance(t, ast.Name) and t.id.startswith("_") \
                            and not t.id.startswith("__"):
                        defined_private[t.id].add(mod)
    private_attrs = []
    for mod, attr, line in attr_uses:
        owners = defined_private.get(attr, set())
        if owners and mod not in owners:
            private_attrs.append(f"{modules[mod].relative_to(ROOT)}:{line} .{attr} "
                                 f"(defined in {', '.join(sorted(owners))})")
    cycles = _cycles(graph)
    top = sorted(p.name for p in (ROOT / "service").glob("*.py"))
    return {
        "private_cross_module": sorted(set(private_imports)) + sorted(set(private_attrs)),
        "cycles": [" -> ".join(c) for c in cycles],
        "long_files": long_files,
        "service_top_modules": top,
        "web_outside_api": sorted({m for m in web if not m.startswith("service.api")}),
    }


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]
    sys.setrecursionlimit(10_000)

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in list(graph):
        if v not in index:
            visit(v)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    res = analyse()
    if args.json:
        print(json.dumps({k: len(v) if isinstance(v, list) else v for k, v in res.items()}))
        return 0
    for key, items in res.items():
        assert isinstance(items, list)
        print(f"{key}: {len(items)}")
        for item in items:
            print(f"    {item}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
