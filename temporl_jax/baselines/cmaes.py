"""CMA-ES (evosax's ``CMA_ES``), one candidate per shot.

evosax is a maintained JAX library whose ask/tell strategies are pure and
jittable, so a generation fits the shot loop as it is: the population is
drawn at the start of a generation, shot one candidate at a time (clipped
into the cube: evosax is told the point actually shot, a repair that keeps
the update consistent with what was measured), and the update happens when
the last candidate's value is in. Default population size (4 + 3 ln 3 = 7
in 3-D), ``sigma`` = 0.25 of the range unconstrained and 0.1 (the safe step)
in the safe variant, whose candidates farther than 0.1 from the previous shot are ramped
to by the shot loop (``core``). evosax minimises, so it is told -x.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from temporl_jax.baselines.core import Method, tree_select


class State(NamedTuple):
    es: Any  # evosax CMA_ES state
    pop: jax.Array  # (P, 3) this generation's candidates (the shot points once shot)
    fit: jax.Array  # (P,) their -x
    i: jax.Array  # int32: the candidate to shoot next
    key: jax.Array


def make(budget: int, safe: bool, *, sigma: float | None = None, population_size: int | None = None) -> Method:
    from evosax.algorithms import CMA_ES

    del budget
    sigma = (0.1 if safe else 0.25) if sigma is None else sigma
    n = 3
    pop_size = int(population_size or 4 + int(3 * jnp.log(n)))
    es = CMA_ES(population_size=pop_size, solution=jnp.zeros(n))
    params = es.default_params.replace(std_init=jnp.asarray(sigma))

    def new_generation(key, es_state):
        pop, es_state = es.ask(key, es_state, params)
        return jnp.clip(pop, 0.0, 1.0), es_state

    def init(key, x0, v0, g0):
        k_init, k_ask, k_next = jax.random.split(key, 3)
        es_state = es.init(k_init, x0, params)
        pop, es_state = new_generation(k_ask, es_state)
        return State(es_state, pop.astype(x0.dtype), jnp.zeros((pop_size,), x0.dtype), jnp.int32(0), k_next)

    def ask(state, prev, key):
        return state.pop[state.i]

    def tell(state, point, value, grad, arrived):
        pop = state.pop.at[state.i].set(point)
        fit = state.fit.at[state.i].set(-value)
        k_tell, k_ask, k_next = jax.random.split(state.key, 3)
        es_state, _ = es.tell(k_tell, pop, fit, state.es, params)
        next_pop, es_state = new_generation(k_ask, es_state)
        done = State(es_state, next_pop.astype(pop.dtype), fit, jnp.int32(0), k_next)
        more = state._replace(pop=pop, fit=fit, i=state.i + 1)
        return tree_select(arrived, tree_select(state.i + 1 == pop_size, done, more), state)

    return Method("cmaes", init, ask, tell)
