"""How a sweep's Spec becomes its groups: one jitted program each.

A group is an algorithm on one MDP, reward-coefficient pair and (robust
presets) training variant, batched over every (gamma, seed) of the grid, or
over the seeds of one gamma with ``Spec.group_by_gamma``. Its name is its
folder under ``<out>/groups/``.
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Any

from experiments.engine.presets import Spec, agent_config, blocks, env_id_of
from temporl_jax.runtime.files import fmt_number

__all__ = ["Group", "group_name", "make_groups", "describe"]


@dataclasses.dataclass
class Group:
    """One jitted program: an algorithm on one MDP and coefficient pair,
    batched over every (gamma, seed) (with group_by_gamma: of one gamma)."""

    name: str
    algo: str
    mdp: int
    c1: float
    c2: float
    env_id: str
    env_kwargs: dict
    config: Any  # the algorithm's Config
    rows: list  # [(gamma, seed), ...] real runs, gamma-major
    notes: list
    variant: str | None = None  # the preset's variant (issue #13), None without a variant axis
    obs: str = "knobs"  # what the agent observes (presets.OBS_SUFFIX)

    def describe_variant(self) -> dict:
        """The group's variant fields for config.json, done.json and summary
        rows (nothing for presets without variants, whose files stay as they were)."""
        return {} if self.variant is None else {"variant": self.variant, "obs": self.obs}

    def stored_config(self) -> dict:
        """The agent config as config.json stores it: the Config's fields, its gamma the one (or the list)
        the batch's rows train with (``folder.trained_gamma``; the Config's own is only their default)."""
        from experiments.engine.folder import trained_gamma
        from temporl_jax.agents import runner

        return dict(runner.config_to_dict(self.config), gamma=trained_gamma(self.rows))

    @property
    def budget(self) -> int:
        """Env steps per seed this config trains (whole chunks)."""
        return self.config.steps_per_chunk * self.config.num_chunks


def group_name(algo: str, mdp: int, c1: float, c2: float, variant: str | None = None,
               gamma: float | None = None) -> str:
    name = f"{algo}_mdp{mdp}_c{fmt_number(float(c1))}-{fmt_number(float(c2))}"
    name = name if variant is None else f"{name}_{variant}"
    return name if gamma is None else f"{name}_gamma{fmt_number(float(gamma))}"


def make_groups(spec: Spec) -> list[Group]:
    """One group per (MDP, c, variant, algorithm), and per gamma with
    ``spec.group_by_gamma`` (gamma outside algorithm: every agent at the first
    gamma lands first)."""
    groups = []
    for block in blocks(spec):
        groups += _block_groups(block)
    return sorted(groups, key=lambda g: g.rows[0][0]) if spec.group_by_gamma else groups


def _split(spec: Spec, variant: dict | None) -> list[tuple]:
    """The gammas of each group: a variant's own (where it sets them) or the
    grid's, all in one group or one group each."""
    gammas = tuple((variant or {}).get("gammas") or spec.gammas)
    return [(g,) for g in gammas] if spec.group_by_gamma else [gammas]


def _block_groups(spec: Spec) -> list[Group]:
    groups = []
    for mdp, (c1, c2), variant in itertools.product(spec.mdps, spec.coefs, spec.variants or (None,)):
        v = variant or {}
        for gammas, algo in itertools.product(_split(spec, variant), spec.algos):
            cfg, notes = agent_config(spec, algo, variant)
            groups.append(Group(
                name=group_name(algo, mdp, c1, c2, v.get("name"), gammas[0] if spec.group_by_gamma else None),
                algo=algo, mdp=mdp, c1=c1, c2=c2, env_id=env_id_of(mdp, v.get("obs", "knobs")),
                env_kwargs=dict(spec.env, **v.get("env", {}), reward_coefficients=[c1, c2]), config=cfg,
                rows=[(g, s) for g in gammas for s in spec.seeds], notes=notes,
                variant=v.get("name"), obs=v.get("obs", "knobs"),
            ))
    return groups


def _budget_note(cfg) -> str:
    """Where the steps trained differ from those asked, how: training runs
    whole chunks (the fewest whole iterations covering eval_every), the
    fewest covering total_timesteps."""
    trained = cfg.steps_per_chunk * cfg.num_chunks
    if trained == cfg.total_timesteps:
        return ""
    return f"; {cfg.total_timesteps:,} steps asked, {trained:,} trained (whole chunks of {cfg.steps_per_chunk:,})"


def describe(spec: Spec) -> str:
    groups = make_groups(spec)
    runs = sum(len(g.rows) for g in groups)
    lines = [
        f"preset {spec.preset}: {len(groups)} groups (one jit each), {runs} runs",
        f"  algos {list(spec.algos)}, MDPs {list(spec.mdps)}, c {[list(c) for c in spec.coefs]}, "
        f"gammas {list(spec.gammas)}, seeds {list(spec.seeds)}",
    ]
    lines += [f"  and {list(b['algos'])} x c {[list(c) for c in b['coefs']]} x gammas {list(b['gammas'])}"
              for b in spec.extra or ()]
    for g in groups:
        own = sorted({gamma for gamma, _ in g.rows})  # a variant's own gammas are named on its line
        lines.append(
            f"  {g.name}: {len(g.rows)} runs x {g.budget:,} env steps "
            f"({g.config.num_chunks} evaluations every {g.config.steps_per_chunk:,} steps, "
            f"{g.config.eval_episodes} episodes)"
            + ("" if set(own) <= set(spec.gammas) else f"; gammas {own}")
            + "".join(f"; {n}" for n in g.notes)
            + _budget_note(g.config)
        )
    return "\n".join(lines)
