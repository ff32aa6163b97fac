"""The house's sizes (issue 35): no module of the library or the experiments over 600 lines, no function over
80 lines but the agents' ``make_train`` (each one jitted training program, kept whole so it reads as the
algorithm). Read from the source (ast), nothing imported: a fraction of a second."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("temporl_jax", "experiments")
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 80


def _sources():
    return [p for package in PACKAGES for p in sorted((ROOT / package).rglob("*.py"))]


def _exempt(rel: str, function: str) -> bool:
    return function == "make_train" and rel.startswith("temporl_jax/agents/")


def long_functions(source: str, rel: str, limit: int = MAX_FUNCTION_LINES) -> list[str]:
    """``rel:line name (n lines)`` of every function or method in ``source`` (the module ``rel``) longer than
    ``limit`` lines, from ``def`` to its last line (a nested function counts in its parent and on its own)."""
    out = []
    for node in ast.walk(ast.parse(source, rel)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            n = node.end_lineno - node.lineno + 1
            if n > limit and not _exempt(rel, node.name):
                out.append((node.lineno, f"{rel}:{node.lineno} {node.name} ({n} lines)"))
    return [text for _, text in sorted(out)]


def _rel(path: pathlib.Path) -> str:
    return path.relative_to(ROOT).as_posix()


def test_the_sources_are_found():
    names = {_rel(p) for p in _sources()}
    assert {"temporl_jax/envs/laser.py", "experiments/engine/units.py", "temporl_jax/agents/ppo.py"} <= names


def test_no_module_over_600_lines():
    long = [f"{_rel(p)} ({n} lines)" for p in _sources() if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES]
    assert not long, f"modules over {MAX_MODULE_LINES} lines (split them by what they hold): {long}"


def test_no_function_over_80_lines_but_make_train():
    long = [f for p in _sources() for f in long_functions(p.read_text(), _rel(p))]
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines (split them into named steps): {long}"


def test_the_check_finds_a_long_function_and_exempts_only_the_agents_make_train():
    body = "\n".join(f"        x{i} = {i}" for i in range(MAX_FUNCTION_LINES - 1))
    src = (f"class A:\n    def method(self):\n{body}\n        return 0\n\n\n"
           f"def make_train():\n{body.replace('        ', '    ')}\n    return 0\n\n\ndef short():\n    return 1\n")
    assert long_functions(src, "experiments/probe.py") == ["experiments/probe.py:2 method (81 lines)",
                                                            "experiments/probe.py:85 make_train (81 lines)"]
    assert long_functions(src, "temporl_jax/agents/probe.py") == ["temporl_jax/agents/probe.py:2 method (81 lines)"]
    assert long_functions(src, "experiments/probe.py", limit=81) == []


if __name__ == "__main__":
    pytest.main([__file__, "-q"])
