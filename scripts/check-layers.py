#!/usr/bin/env python3
"""Checks the layering rules of ARCHITECTURE.md against the code.

Reads every `src/**/*.rs` (outside `#[cfg(test)]` modules), collects the
`crate::…` paths each module names, and fails (exit 1) when

1. two modules (files) import each other, directly or through others
   (an import cycle);
2. two top-level folders import each other in a cycle;
3. a folder imports from a folder above it in LAYERS (the numerical core
   `sim`, `collide`, `fluid` may use `sim` only; nothing below `serve`
   uses `serve` or `cli`; …);
4. the numerical core names a crate it must not know: serde, tokio, axum,
   rerun, plotters, tower, reqwest, clap;
and warns (without failing) when a file is longer than MAX_FILE_LINES or a
function longer than MAX_FN_LINES (unit-test modules aside): those are
split as they are touched; the warnings list what is left.

Run it from anywhere: `python3 scripts/check-layers.py`. CI runs it.
"""

import pathlib
import re
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
SRC = ROOT / "src"

# Which top-level modules each one may import (besides itself).
CORE = {"sim", "collide", "fluid"}
ALLOWED = {
    "sim": set(),
    "collide": {"sim"},
    "fluid": {"sim"},
    "scene": CORE,
    "run": CORE | {"scene"},
    "io": CORE | {"scene", "run"},
    "study": CORE | {"scene", "run", "io"},
    "serve": CORE | {"scene", "run", "io", "study"},
    "cli": CORE | {"scene", "run", "io", "study", "serve"},
}
CORE_BANNED = ["serde", "serde_json", "tokio", "axum", "rerun", "plotters", "tower", "tower_http", "reqwest", "clap"]
MAX_FILE_LINES = 1000
MAX_FN_LINES = 150


def strip_tests(text: str) -> str:
    """The text before the first `#[cfg(test)]` (unit tests sit at the end)."""
    return text.split("#[cfg(test)]")[0]


def strip_comments(text: str) -> str:
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    return re.sub(r"//[^\n]*", "", text)


def module_of(path: pathlib.Path) -> tuple:
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] in ("mod", "lib", "main"):
        parts = parts[:-1]
    return tuple(parts)


def expand_use(text: str):
    """Every `crate::a::b…` path named, with `crate::x::{a, b::c}` groups
    expanded one level deep (enough to resolve modules)."""
    out = []
    for m in re.finditer(r"crate((?:::[A-Za-z_][A-Za-z0-9_]*)+)(::\{([^{}]*(?:\{[^{}]*\}[^{}]*)*)\})?", text):
        base = [p for p in m.group(1).split("::") if p]
        out.append(base)
        if m.group(3):
            for item in re.split(r",(?![^{]*\})", m.group(3)):
                item = item.strip()
                if not item:
                    continue
                head = re.match(r"([A-Za-z_][A-Za-z0-9_]*(?:::[A-Za-z_][A-Za-z0-9_]*)*)", item)
                if head:
                    out.append(base + head.group(1).split("::"))
    return out


def main() -> int:
    files = sorted(SRC.rglob("*.rs"))
    modules = {module_of(p): p for p in files}
    problems = []
    warnings = []
    edges = {}
    for mod, path in modules.items():
        raw = path.read_text(encoding="utf-8")
        text = strip_comments(strip_tests(raw))
        targets = set()
        for parts in expand_use(text):
            # the longest prefix that is a module
            for n in range(len(parts), 0, -1):
                cand = tuple(parts[:n])
                if cand in modules:
                    if cand != mod and not (len(mod) > len(cand) and mod[: len(cand)] == cand):
                        targets.add(cand)
                    break
        edges[mod] = targets
        top = mod[0] if mod else None
        if top in ALLOWED:
            for t in targets:
                if t[0] != top and t[0] not in ALLOWED[top]:
                    problems.append(f"{path.relative_to(ROOT)}: `{top}` may not import from `{t[0]}` (crate::{'::'.join(t)})")
        if top in CORE:
            for crate_name in CORE_BANNED:
                if re.search(rf"(?<![A-Za-z0-9_:]){crate_name}::", text) or re.search(rf"\buse {crate_name}\b", text) or re.search(rf"derive\([^)]*\b(Serialize|Deserialize)\b", text):
                    problems.append(f"{path.relative_to(ROOT)}: the numerical core must not use `{crate_name}`")
                    break
        # sizes
        body = strip_tests(raw)
        n_lines = body.count("\n")
        if n_lines > MAX_FILE_LINES:
            warnings.append(f"{path.relative_to(ROOT)}: {n_lines} lines outside unit tests (at most {MAX_FILE_LINES})")
        warnings.extend(long_functions(path, body))

    # module-level cycles (Tarjan)
    for comp in sccs(edges):
        if len(comp) > 1:
            names = ", ".join("::".join(m) or "crate" for m in sorted(comp))
            problems.append(f"import cycle between modules: {names}")
    # folder-level cycles
    top_edges = {}
    for mod, ts in edges.items():
        if not mod:
            continue
        for t in ts:
            if t[0] != mod[0]:
                top_edges.setdefault(mod[0], set()).add(t[0])
    for comp in sccs(top_edges):
        if len(comp) > 1:
            problems.append(f"import cycle between folders: {', '.join(sorted(comp))}")

    for w in warnings:
        print(f"warning: {w}")
    for p in problems:
        print(p)
    if problems:
        print(f"check-layers: {len(problems)} problem(s)")
        return 1
    print(f"check-layers: {len(modules)} modules, no cycles, layering kept")
    return 0


def long_functions(path: pathlib.Path, body: str):
    out = []
    lines = body.split("\n")
    fn_re = re.compile(r"^(\s*)(pub(\([a-z]+\))? )?(const )?(async )?fn ([a-z_][a-z0-9_]*)")
    i = 0
    while i < len(lines):
        m = fn_re.match(lines[i])
        if m and not lines[i].rstrip().endswith(";"):
            indent = m.group(1)
            j = i
            # find the closing brace at the same indentation
            while j < len(lines) and not (lines[j].startswith(indent + "}") and len(lines[j]) - len(lines[j].lstrip()) == len(indent)):
                j += 1
            length = j - i + 1
            if length > MAX_FN_LINES:
                out.append(f"{path.relative_to(ROOT)}:{i + 1}: fn {m.group(6)} is {length} lines (at most {MAX_FN_LINES})")
            i += 1
        else:
            i += 1
    return out


def sccs(graph):
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]
    nodes = set(graph) | {t for ts in graph.values() for t in ts}

    def visit(v):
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
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            out.append(comp)

    sys.setrecursionlimit(10000)
    for v in sorted(nodes):
        if v not in index:
            visit(v)
    return out


if __name__ == "__main__":
    sys.exit(main())
