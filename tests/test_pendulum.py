"""The agents on an environment that is not ours: gymnax's Pendulum-v1.

Pendulum-v1 (actions in [-2, 2], no termination, 200-step episodes, reward
-(theta^2 + 0.1 theta_dot^2 + 0.001 u^2)) is the standard continuous-control
check. A random policy scores about -1200 per episode; a policy that swings
the pendulum up and holds it scores about -150 (the starts hanging down cost
~-300 or more even when solved, the ones near the top ~0). Published
returns of solved policies:

- gymnax's README (RobertTLange/gymnax, "Implemented Accelerated
  Environments"): the gymnax-blines PPO checkpoint on Pendulum-v1, R = -130.
- Stable-Baselines3's RL Zoo models on the Hugging Face hub: sb3/sac-Pendulum-v1
  -176.33 +/- 101.55 (20k steps, lr 1e-3), sb3/ppo-Pendulum-v1 -272.21 +/- 159.73
  (1e5 steps, gSDE); the standard deviation is over evaluation episodes.
- rejax (keraJLi/rejax, configs/gymnax/pendulum.yaml) tunes its PPO for 150k and
  its SAC for 10k env steps on gymnax's Pendulum-v1.

Measured here (final = mean of the last three evaluations of 10
deterministic episodes each). This test, 2 seeds: PPO -152 / -148 after 100k
steps, SAC -237 / -157 after 8k steps (Python 3.12, jax 0.11.2; -150 / -152
and -195 / -154 on Python 3.11, jax 0.10.2), from about -1000 / -1700 at the
first evaluation. ``python -m experiments.bench --no-env --pendulum``, 5
seeds: PPO median -170 (-120 .. -187) after 200k steps, SAC median -157
(-130 .. -165) after 20k steps. The test asks for the published level with
SB3's spread as the margin: the median over seeds better than -250, every
seed better than -400.

Marked slow (about a minute on 2 cores); it runs in ``make test``.
"""

import numpy as np
import pytest

import jax

from experiments.tools.bench import train_pendulum  # the settings, shared with bench --pendulum
from temporl_jax.agents import common, evaluate


@pytest.fixture(scope="module")
def pendulum():
    import gymnax

    return gymnax.make("Pendulum-v1")


def test_evaluation_reports_what_the_env_has(pendulum):
    env, params = pendulum
    assert evaluate.terminal_info_metrics(env, params) == {}  # return, length, terminated, truncated only
    wrapped = common.unit_action_env(env, params)
    assert isinstance(wrapped, common.UnitActionEnv) and wrapped.name == "Pendulum-v1"
    assert wrapped.action_space(params).low == -1.0 and wrapped.action_space(params).high == 1.0
    np.testing.assert_allclose(wrapped.scale(np.array([-1.0, 0.0, 1.0])), [-2.0, 0.0, 2.0])
    m = evaluate.evaluate(wrapped, params, lambda obs: -obs[2:3] / 8.0, jax.random.key(0), 4)
    assert sorted(m) == sorted(evaluate.BASE_EVAL_KEYS)
    assert float(m["length"]) == 200.0 and float(m["truncated"]) == 1.0 and float(m["terminated"]) == 0.0
    assert -2000.0 < float(m["return"]) < 0.0


def test_laser_env_keeps_its_metrics_and_actions():
    import temporl_jax

    env, params = temporl_jax.make("TempoRL-MDP2")
    assert evaluate.terminal_info_metrics(env, params) == evaluate.LASER_INFO_METRICS  # EVAL_KEYS
    assert common.unit_action_env(env, params) is env  # [-1, 1]^3 already: not wrapped


@pytest.mark.slow
def test_ppo_learns_pendulum():
    first, final, m = train_pendulum("ppo", total_timesteps=100_000, eval_every=20_000)
    print("PPO Pendulum-v1 first", first, "final", final)
    assert np.all(first < -500.0)  # it did have something to learn
    assert np.median(final) > -250.0 and np.all(final > -400.0), final
    assert np.all(np.asarray(m["length"]) == 200.0)


@pytest.mark.slow
def test_sac_learns_pendulum():
    first, final, _ = train_pendulum("sac", total_timesteps=8_000, eval_every=1_000)
    print("SAC Pendulum-v1 first", first, "final", final)
    assert np.all(first < -500.0)
    assert np.median(final) > -250.0 and np.all(final > -400.0), final
