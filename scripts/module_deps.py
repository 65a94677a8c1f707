#!/usr/bin/env python3
"""Module-level dependencies of a crate, read from its sources.

Prints one line per top-level module: the crate's other top-level modules it
names (through `crate::x`, `use crate::{x, ...}` or, in a binary, the library
crate's name), and the cycles among them. Used for ARCHITECTURE.md's picture
and by the test that keeps the layers acyclic (`tests/layers.rs` in each
crate reads the same rule). Usage: module_deps.py SRC_DIR [LIB_NAME]
"""
import re
import sys
from pathlib import Path


def top_module(src: Path, path: Path) -> str:
    rel = path.relative_to(src).with_suffix("")
    parts = rel.parts
    if parts[-1] == "mod":
        parts = parts[:-1]
    return parts[0] if parts else "lib"


def strip_comments(text: str) -> str:
    text = re.sub(r"//[^\n]*", "", text)
    return re.sub(r"/\*.*?\*/", "", text, flags=re.S)


def referenced(text: str, roots: list[str], modules: set[str]) -> set[str]:
    found = set()
    for root in roots:
        for m in re.finditer(rf"\b{root}::(\{{[^;]*?\}}|\w+)", text, flags=re.S):
            body = m.group(1)
            if body.startswith("{"):
                # a `use crate::{a::b, c}` group: the first segment of each path
                depth, item, names = 0, "", []
                for ch in body[1:-1]:
                    if ch == "{":
                        depth += 1
                    elif ch == "}":
                        depth -= 1
                    if ch == "," and depth == 0:
                        names.append(item)
                        item = ""
                    else:
                        item += ch
                names.append(item)
                for name in names:
                    head = name.strip().split("::")[0].strip()
                    if head in modules:
                        found.add(head)
            elif body in modules:
                found.add(body)
    return found


def graph(src: Path, lib_name: str | None):
    files = sorted(p for p in src.rglob("*.rs"))
    modules = {top_module(src, p) for p in files} - {"lib", "main"}
    roots = ["crate"] + ([lib_name] if lib_name else [])
    edges: dict[str, set[str]] = {m: set() for m in modules}
    for path in files:
        module = top_module(src, path)
        if module not in edges:
            continue
        refs = referenced(strip_comments(path.read_text()), roots, modules)
        edges[module] |= refs - {module}
    return edges


def cycles(edges):
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            scc = []
            while True:
                w = stack.pop()
                on.discard(w)
                scc.append(w)
                if w == v:
                    break
            if len(scc) > 1:
                out.append(sorted(scc))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def main():
    src = Path(sys.argv[1])
    lib_name = sys.argv[2] if len(sys.argv) > 2 else None
    edges = graph(src, lib_name)
    for module in sorted(edges):
        print(f"{module:<12} -> {', '.join(sorted(edges[module])) or '(nothing)'}")
    found = cycles(edges)
    print("cycles:", "; ".join(" <-> ".join(c) for c in found) if found else "none")


if __name__ == "__main__":
    main()
