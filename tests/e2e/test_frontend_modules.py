"""The browser frontend's module structure, read from the source (no browser, fast).

The ES modules of frontend/ (app.js and js/*.js) must import each other without a
cycle, and the page's state (js/state.js) is assigned only by js/state.js: the other
modules read it through its read-only view and subscribe to its changes
(docs/frontend.md).
"""

from __future__ import annotations

import re
from pathlib import Path

FRONTEND = Path(__file__).resolve().parents[2] / "frontend"

# `import { a, b } from "./x.js";` and `import x from "../js/y.js"` (multi-line lists
# included); also the bare `import "./x.js"` and the re-exporting `export … from`
IMPORT = re.compile(
    r"""^\s*(?:import|export)\b[^;'"]*?(?:\bfrom\s*)?["'](\.{1,2}/[^"']+)["']""", re.M | re.S
)
# an assignment into the state's view or into a state-like object another module owns:
# `state.x = …`, `state.x += …`, `state.x[i] = …`, `delete state.x`, `ui.x = …`
STATE_WRITE = re.compile(
    r"""\b(?:state|ui)\s*(?:\.\s*\w+|\[[^\]]*\])+\s*(?:[-+*/%&|^]|\*\*|<<|>>>?|&&|\|\||\?\?)?=(?!=)"""
    r"""|\bdelete\s+(?:state|ui)\s*[.\[]"""
    r"""|\b(?:state|ui)\s*(?:\.\s*\w+|\[[^\]]*\])+\s*(?:\+\+|--)"""
)


def strip_comments(src: str) -> str:
    """The source without // and /* */ comments (strings kept: imports live in them)."""
    out: list[str] = []
    i, n = 0, len(src)
    quote: str | None = None
    while i < n:
        c = src[i]
        if quote:
            out.append(c)
            if c == "\\" and i + 1 < n:
                out.append(src[i + 1])
                i += 2
                continue
            if c == quote:
                quote = None
            i += 1
        elif c in "\"'`":
            quote = c
            out.append(c)
            i += 1
        elif src.startswith("//", i):
            j = src.find("\n", i)
            i = n if j < 0 else j
        elif src.startswith("/*", i):
            j = src.find("*/", i + 2)
            i = n if j < 0 else j + 2
        else:
            out.append(c)
            i += 1
    return "".join(out)


def modules() -> dict[str, Path]:
    """The frontend's modules, by their path relative to frontend/ ("js/state.js")."""
    files = [FRONTEND / "app.js", *sorted((FRONTEND / "js").glob("*.js"))]
    return {f.relative_to(FRONTEND).as_posix(): f for f in files}


def import_graph() -> dict[str, set[str]]:
    """module → the frontend modules it imports (relative specifiers only)."""
    mods = modules()
    graph: dict[str, set[str]] = {}
    for name, path in mods.items():
        deps: set[str] = set()
        for spec in IMPORT.findall(strip_comments(path.read_text(encoding="utf-8"))):
            target = (path.parent / spec).resolve().relative_to(FRONTEND).as_posix()
            assert target in mods, f"{name} imports {spec}, which is not a frontend module"
            deps.add(target)
        graph[name] = deps
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every elementary cycle reachable by a depth-first walk, each once, as a path."""
    cycles: list[list[str]] = []
    seen: set[frozenset[str]] = set()
    colour: dict[str, int] = {}  # 1: on the stack, 2: done
    stack: list[str] = []

    def visit(node: str) -> None:
        colour[node] = 1
        stack.append(node)
        for dep in sorted(graph.get(node, ())):
            if colour.get(dep) == 1:
                cycle = stack[stack.index(dep) :] + [dep]
                key = frozenset(cycle)
                if key not in seen:
                    seen.add(key)
                    cycles.append(cycle)
            elif colour.get(dep) is None:
                visit(dep)
        stack.pop()
        colour[node] = 2

    for node in sorted(graph):
        if colour.get(node) is None:
            visit(node)
    return cycles


def test_the_parser_finds_imports_and_cycles() -> None:
    src = (
        'import { a } from "./a.js";\nimport {\n  b,\n  c,\n} from "./b.js";\n'
        '// import { z } from "./z.js";\nexport { d } from "./d.js";\n'
    )
    assert IMPORT.findall(strip_comments(src)) == ["./a.js", "./b.js", "./d.js"]
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c", "a"]]
    assert find_cycles({"a": {"b"}, "b": set(), "c": {"a", "b"}}) == []
    for write in [
        "state.status = 1",
        "state.x += 1",
        "state.cams[0] = c",
        "delete state.x",
        "ui.tel = t",
        "state.n++",
    ]:
        assert STATE_WRITE.search(write), write
    for read in [
        "state.status === 1",
        "const s = state.status",
        "if (state.tel) x = 1",
        "f(state.x) == 2",
    ]:
        assert not STATE_WRITE.search(read), read


def test_the_frontend_modules_import_without_a_cycle() -> None:
    graph = import_graph()
    assert "js/state.js" in graph
    assert graph["app.js"], "app.js imports the page's modules"
    assert find_cycles(graph) == []


def test_only_the_state_module_assigns_the_state() -> None:
    writers = {}
    for name, path in modules().items():
        if name == "js/state.js":
            continue
        src = strip_comments(path.read_text(encoding="utf-8"))
        hits = [m.group(0) for m in STATE_WRITE.finditer(src)]
        if hits:
            writers[name] = hits
    assert writers == {}
    # and the old shared object is gone
    for name, path in modules().items():
        assert not re.search(r"\bui\s*[.\[]", strip_comments(path.read_text(encoding="utf-8"))), (
            name
        )
