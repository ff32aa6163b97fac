"""The library's import graph (issue 35 item 6): no import circle beyond the ones still listed here, none held
open by a lazy import (every import statement counts, top-level or inside a function), and no import of the
experiments/ code. Read from the source (ast), nothing imported: a fraction of a second."""

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
# circles not yet broken (issue 35 item 6), each to leave this list when it is
KNOWN: list = []


def _modules(package: str) -> dict:
    out = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
        out[name[: -len(".__init__")] if name.endswith(".__init__") else name] = path
    return out


def import_edges(package: str = "temporl_jax") -> tuple[dict, set]:
    """(modules, {(importer, imported)}): every import statement of the package's modules, relative ones
    resolved; ``from pkg import name`` counts as an import of ``pkg.name`` where that is a module, else of
    ``pkg``; other packages' modules appear by their top-level name."""
    mods = _modules(package)
    edges = set()
    for name, path in mods.items():
        here = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    base = ".".join(here[: len(here) - node.level + 1] + ([node.module] if node.module else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            else:
                continue
            for t in targets:
                parts = t.split(".")
                hit = next((".".join(parts[:k]) for k in range(len(parts), 0, -1) if ".".join(parts[:k]) in mods),
                           parts[0])
                if hit != name:
                    edges.add((name, hit))
    return mods, edges


def circles(nodes, edges) -> list[set]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    succ = {n: sorted(b for a, b in edges if a == n and b in nodes) for n in nodes}
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]
    for root in sorted(nodes):
        if root in index:
            continue
        work = [(root, iter(succ[root]))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = set()
                    while True:
                        x = stack.pop()
                        on.discard(x)
                        comp.add(x)
                        if x == v:
                            break
                    if len(comp) > 1:
                        out.append(comp)
            elif w not in index:
                index[w] = low[w] = counter[0]
                counter[0] += 1
                stack.append(w)
                on.add(w)
                work.append((w, iter(succ[w])))
            elif w in on:
                low[v] = min(low[v], index[w])
    return out


def test_the_circle_finder_finds_a_circle_and_no_false_one():
    nodes = {"a", "b", "c", "d"}
    assert circles(nodes, {("a", "b"), ("b", "c"), ("c", "a"), ("c", "d")}) == [{"a", "b", "c"}]
    assert circles(nodes, {("a", "b"), ("b", "c"), ("a", "c"), ("d", "a")}) == []


def test_no_import_circle_in_the_library_but_the_known_ones():
    mods, edges = import_edges()
    found = circles(set(mods), edges)
    new = [sorted(c) for c in found if not any(c <= k for k in KNOWN)]
    assert not new, f"import circles (every import counts, lazy ones too): {new}"
    assert ("temporl_jax.cli.optimum_cli", "temporl_jax.cli") not in edges  # broken: both import runtime.arguments
    assert ("temporl_jax.cli", "temporl_jax.cli.optimum_cli") in edges  # the dispatcher imports the command
    assert ("temporl_jax.envs.params", "temporl_jax.envs.laser") not in edges  # both build on envs.laser_params
    # the env registry lives in envs/ (the package re-exports it): no arrow from envs/ up to the package
    assert not [e for e in edges if e[0].startswith("temporl_jax.envs") and e[1] == "temporl_jax"]


def test_importing_the_package_loads_neither_jax_nor_gymnax():
    """The registry's names are re-exported at import (envs.ids, envs.registry) without the env modules."""
    import subprocess
    import sys

    code = ("import sys, temporl_jax; assert callable(temporl_jax.make) and temporl_jax.ENV_IDS; "
            "print(sorted(m for m in ('jax', 'gymnax', 'temporl_jax.envs.laser') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True).stdout
    assert out.strip() == "[]"


def test_the_library_never_imports_the_experiments():
    _, edges = import_edges()
    assert not [e for e in edges if e[1] == "experiments"]


# The library's rooms from the bottom up (issue 35 item 6). An import between two rooms goes down this list:
# the CLI may use everything, the process plumbing nothing of ours. adapters/ (Gymnasium, SB3) is a side
# tower over the environments that borrows the CLI's pulse figure for rendering.
ROOMS = ["runtime", "physics", "laser", "envs", "agents", "baselines", "controllers", "control", "cli", "adapters"]


def _room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "temporl_jax"


def test_the_root_is_a_few_rooms():
    mods, _ = import_edges()
    loose = sorted(m for m in mods if m.count(".") == 1 and (ROOT / (m.replace(".", "/") + ".py")).is_file())
    assert loose == ["temporl_jax.__main__"], f"modules at the package's root, outside every room: {loose}"
    assert {_room(m) for m in mods} - {"temporl_jax", "__main__"} == set(ROOMS)


def arrows_up(edges) -> list:
    return sorted((a, b) for a, b in edges if b.startswith("temporl_jax.") and _room(a) in ROOMS
                  and _room(b) in ROOMS and ROOMS.index(_room(b)) > ROOMS.index(_room(a)))


def test_every_arrow_between_rooms_goes_down_and_none_to_the_package_root():
    _, edges = import_edges()
    assert arrows_up({("temporl_jax.control.loop", "temporl_jax.cli.checks"),
                      ("temporl_jax.cli", "temporl_jax.control.loop")}) == [("temporl_jax.control.loop",
                                                                              "temporl_jax.cli.checks")]
    up = arrows_up(edges)
    assert not up, f"imports up the rooms' order {ROOMS}: {sorted(up)}"
    to_root = sorted(a for a, b in edges if b == "temporl_jax" and _room(a) in ROOMS)
    assert not to_root, f"library modules importing the package root (its names are re-exports): {to_root}"

