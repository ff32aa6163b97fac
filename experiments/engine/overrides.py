"""Sweep overrides given as text: ``--set ALGO.FIELD=VALUE``, ``--env FIELD=VALUE``,
``--coefs``, ``--seeds`` and counts, each read into the type its field expects
(a ValueError names the item and what was expected)."""

from __future__ import annotations

import dataclasses
import json

from experiments.engine.presets import ALGOS, config_fields

def parse_value(text: str):
    """An --env value: JSON (numbers, true/false, null, [lists]), else a
    comma-separated tuple ("1,2"), else the string itself."""
    t = text.strip()
    low = t.lower()
    if low in ("true", "false"):
        return low == "true"
    if low in ("none", "null"):
        return None
    try:
        v = json.loads(t)
        return tuple(v) if isinstance(v, list) else v
    except json.JSONDecodeError:
        pass
    if "," in t:
        return tuple(parse_value(p) for p in t.split(",") if p.strip())
    return t


def _as_bool(t: str) -> bool:
    if t.lower() not in ("true", "false"):
        raise ValueError(t)
    return t.lower() == "true"


def _as_int(t: str) -> int:
    try:
        return int(t)
    except ValueError:
        v = float(t)  # 1e5
        if not v.is_integer():
            raise
        return int(v)


def _as_ints(t: str) -> tuple:
    return tuple(_as_int(p) for p in t.strip("()[] ").split(",") if p.strip())


# The text forms of --set values, by the type of the Config field's default.
_FIELD_TEXT = ((bool, "true or false", _as_bool), (int, "an integer", _as_int), (float, "a number", float),
               (tuple, "integers like 64,64", _as_ints))


def parse_setting(algo: str, field: str, text: str):
    """A --set value read as the type of the Config field's default (a
    float where the default is None); "none" or "null" is None."""
    f = config_fields(algo).get(field)
    if f is None:
        return parse_value(text)  # resolve() names the unknown field
    default = None if f.default is dataclasses.MISSING else f.default
    t = text.strip()
    if t.lower() in ("none", "null"):
        return None
    for typ, what, read in _FIELD_TEXT:
        if isinstance(default, typ) or (default is None and typ is float):
            try:
                return read(t)
            except ValueError:
                raise ValueError(f"{algo}.{field} expects {what}, got {text!r}") from None
    return t


def parse_pair(text: str) -> tuple:
    """A --coefs pair "C1,C2"."""
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        return float(parts[0]), float(parts[1])
    except ValueError:
        raise ValueError(f"expected pairs C1,C2 like 1,1 or 0,1; got {text!r}") from None


def parse_seeds(text: str):
    """--seeds: a count "5" (seeds 0..4, so at least 1) or a comma list "0,3,7"
    (one seed alone: "5," is seed 5). "0" is refused with the spelling of
    seed 0 alone, the one case where a count and a seed read alike."""
    t = text.strip()
    try:
        seeds = int(t) if "," not in t else tuple(int(x) for x in t.split(",") if x.strip())
    except ValueError:
        seeds = None
    if seeds is None or (isinstance(seeds, tuple) and (not seeds or min(seeds) < 0)):
        raise ValueError(f"expected a count (e.g. 5) or a comma list of non-negative seeds (e.g. 0,3,7; one seed "
                         f"alone: 5,); got {text!r}")
    if seeds == 0:
        raise ValueError("'0' is a count of seeds, and a count must be >= 1; for seed 0 alone write --seeds 0, "
                         "(a comma makes a list)")
    if isinstance(seeds, int) and seeds < 0:
        raise ValueError(f"a count of seeds must be >= 1, got {text!r}")
    return seeds


def text_overrides(settings: list[str], env_items: list[str], algos) -> tuple[dict, dict]:
    """(agent, env) overrides of ``--set ALGO.FIELD=VALUE`` items (ALGO may be
    "all": every algorithm of ``algos`` with that field) and ``--env
    FIELD=VALUE`` items; ValueError names a malformed one."""
    agent = {}
    for item in settings:
        lhs, eq, rhs = item.partition("=")
        algo, dot, field = lhs.strip().partition(".")
        algo, field = algo.lower(), field.strip()
        if not eq or not dot or not field:
            raise ValueError(f"--set expects ALGO.FIELD=VALUE (e.g. sac.hidden=64,64), got {item!r}")
        if algo != "all" and algo not in ALGOS:
            raise ValueError(f"--set {item!r}: unknown algorithm {algo!r}; expected one of {list(ALGOS)} or 'all'")
        targets = [a for a in algos if field in config_fields(a)] if algo == "all" else [algo]
        if not targets:
            raise ValueError(f"--set {item!r}: no algorithm in {list(algos)} has a field {field!r}")
        for a in targets:
            agent.setdefault(a, {})[field] = parse_setting(a, field, rhs)
    env = {}
    for item in env_items:
        k, eq, v = item.partition("=")
        if not eq or not k.strip():
            raise ValueError(f"--env expects FIELD=VALUE (e.g. b_integral=1.5), got {item!r}")
        env[k.strip()] = parse_value(v)
    return agent, env
