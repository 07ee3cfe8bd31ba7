"""The package's import graph between its subpackages, and whether it has a cycle.

Every import counts, at module level or inside a function (a lazy import still ties the two
subpackages together: ``warp -> match`` for a thread pool was such a cycle). Nodes are the top-level
parts of the package (``torchretarget.match``, ``torchretarget.cli``, ...; the package's own
``__init__`` is ``torchretarget``); imports inside one part are not edges.

    python scripts/import_graph.py            # prints the edges; exit 1 and the cycle if there is one
    python scripts/import_graph.py --quiet    # only the verdict
"""
from __future__ import annotations

import argparse
import ast
import pathlib
import sys
from typing import Dict, List, Optional, Set

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "torchretarget"


def _part(module: str, package: str) -> Optional[str]:
    """``torchretarget.match.assign`` -> ``torchretarget.match``; None outside the package."""
    parts = module.split(".")
    if parts[0] != package:
        return None
    return ".".join(parts[:2])


def _is_module(name: str, root: pathlib.Path) -> bool:
    """Whether dotted ``name`` is a module or package below ``root`` (not an attribute of one)."""
    rel = pathlib.Path(*name.split(".")[1:])
    return (root / rel).with_suffix(".py").is_file() or (root / rel / "__init__.py").is_file()


def _module_name(path: pathlib.Path, root: pathlib.Path) -> str:
    rel = path.relative_to(root.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def import_graph(root: pathlib.Path = PACKAGE) -> Dict[str, Set[str]]:
    """``{part: {parts it imports}}`` over every ``.py`` file below ``root`` (the package's folder).

    The package ``__init__``'s lazy re-exports (module names in strings, imported on first use) are
    not edges: it sits above every part."""
    graph: Dict[str, Set[str]] = {}
    for path in sorted(root.rglob("*.py")):
        module = _module_name(path, root)
        is_pkg = path.name == "__init__.py"
        src = _part(module, root.name) if module != root.name else root.name
        graph.setdefault(src, set())
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            targets: List[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:  # relative: resolve against this module's package
                    base = module.split(".") if is_pkg else module.split(".")[:-1]
                    base = base[:len(base) - node.level + 1]
                    stem = ".".join(base + ([node.module] if node.module else []))
                else:
                    stem = node.module or ""
                # "from . import x": x is a submodule (a target of its own) or a name of the package
                targets = [stem] if node.module else [f"{stem}.{a.name}" if _is_module(f"{stem}.{a.name}", root)
                                                      else stem for a in node.names]
            for t in targets:
                dst = _part(t, root.name) if t != root.name else root.name
                if dst is not None and dst != src:
                    graph[src].add(dst)
    return graph


def find_cycle(graph: Dict[str, Set[str]]) -> Optional[List[str]]:
    """One cycle ``[a, b, ..., a]`` of ``graph``, or None (depth-first search, colours)."""
    colour: Dict[str, int] = {}
    stack: List[str] = []

    def visit(n: str) -> Optional[List[str]]:
        colour[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if colour.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if colour.get(m) is None:
                found = visit(m)
                if found:
                    return found
        stack.pop()
        colour[n] = 2
        return None

    for n in sorted(graph):
        if colour.get(n) is None:
            found = visit(n)
            if found:
                return found
    return None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quiet", action="store_true", help="print only the verdict")
    p.add_argument("--root", type=pathlib.Path, default=PACKAGE, help="the package folder (default: torchretarget/)")
    args = p.parse_args(argv)
    graph = import_graph(args.root)
    if not args.quiet:
        for src in sorted(graph):
            print(f"{src} -> {', '.join(sorted(graph[src])) or '-'}")
    cycle = find_cycle(graph)
    if cycle:
        print("import cycle: " + " -> ".join(cycle), file=sys.stderr)
        return 1
    print(f"no import cycle among {len(graph)} parts of {args.root.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
