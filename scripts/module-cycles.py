#!/usr/bin/env python3
"""Import cycles between groundcam's top-level modules.

An edge A -> B is any `crate::B` path in the code (comments stripped) of module A
(`src/A.rs` or `src/A/**`). With --no-tests, files named `*tests.rs` and everything from a
`#[cfg(test)]` line on are left out. Prints each strongly connected component with more than
one module, and exits 1 if there is any.
Usage: python3 scripts/module-cycles.py [--no-tests] [SRC_DIR]
"""
import pathlib
import re
import sys

args = [a for a in sys.argv[1:] if a != "--no-tests"]
no_tests = "--no-tests" in sys.argv[1:]
src = pathlib.Path(args[0] if args else "src")
mods = re.findall(r"^pub mod (\w+);", (src / "lib.rs").read_text(), re.M)
edges = {m: set() for m in mods}
for m in mods:
    files = [src / f"{m}.rs"] + sorted((src / m).rglob("*.rs")) if (src / m).is_dir() else [src / f"{m}.rs"]
    for f in files:
        if not f.exists() or (no_tests and f.name.endswith("tests.rs")):
            continue
        text = f.read_text()
        if no_tests and "#[cfg(test)]" in text:
            text = text[: text.index("#[cfg(test)]")]
        text = re.sub(r"//[^\n]*", "", text)
        for b in re.findall(r"\bcrate::(\w+)", text):
            if b in edges and b != m:
                edges[m].add(b)
        # `use crate::{a, b::c}` groups
        for group in re.findall(r"\bcrate::\{([^}]*)\}", text):
            for b in re.findall(r"(?:^|,)\s*(\w+)", group):
                if b in edges and b != m:
                    edges[m].add(b)

index, low, stack, on, sccs, counter = {}, {}, [], set(), [], [0]
def strong(v):
    index[v] = low[v] = counter[0]; counter[0] += 1
    stack.append(v); on.add(v)
    for w in edges[v]:
        if w not in index:
            strong(w); low[v] = min(low[v], low[w])
        elif w in on:
            low[v] = min(low[v], index[w])
    if low[v] == index[v]:
        comp = []
        while True:
            w = stack.pop(); on.discard(w); comp.append(w)
            if w == v:
                break
        sccs.append(comp)
sys.setrecursionlimit(10000)
for v in mods:
    if v not in index:
        strong(v)
cycles = [sorted(c) for c in sccs if len(c) > 1]
for c in cycles:
    inner = sorted(f"{a}->{b}" for a in c for b in edges[a] if b in c)
    print(f"cycle of {len(c)}: {', '.join(c)}\n  edges: {' '.join(inner)}")
print(f"{len(mods)} top-level modules, {sum(len(e) for e in edges.values())} edges, {len(cycles)} cycle(s)")
sys.exit(1 if cycles else 0)
