"""Issue 39's fix candidates, default-off: the start mix (training episodes from
rho_0's bad part) and SAC's reward scale.

- the mix's share of bad starts is the asked fraction plus rho_0's own share of
  the rest, every bank start is bad, and evaluation still starts from rho_0;
- with the defaults a short PPO / SAC run is bit-identical to one trained
  without the training-env hook (the code path before the fixes existed);
- out-of-range fractions and scales are one-line errors naming the field.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

from temporl_jax.agents import common, ppo, sac
from temporl_jax.envs.registry import make


@pytest.fixture(scope="module")
def mdp1():
    env, params = make("TempoRL-MDP1", full_info=False)
    return env, params, common.bad_start_bank(env, params, draws=1024)


def _terminated_at_reset(env, params, mix, n=1000, seed=1):
    _, states = jax.vmap(mix.reset, in_axes=(0, None))(jax.random.split(jax.random.PRNGKey(seed), n), params)
    return np.asarray(jax.jit(jax.vmap(lambda s: env.is_terminated(s, params)))(states))


def test_bank_holds_only_bad_starts_at_rho0s_rate(mdp1):
    env, params, bank = mdp1
    assert bank.ndim == 2 and bank.shape[1] == 3
    # every bank start terminates where it stands (L1 >= l1_max)
    states = jax.vmap(lambda s: env.reset(jax.random.PRNGKey(0), params)[1].replace(state=s))(bank)
    assert np.all(np.asarray(jax.vmap(lambda s: env.is_terminated(s, params))(states)))
    # ~5-6 % of rho_0's starts are bad on MDP-1 (results/seed-failures): 1024 draws, 3-sigma band
    rate = len(bank) / 1024
    assert 0.03 < rate < 0.09, rate


def test_start_mix_fraction_of_bad_starts(mdp1):
    env, params, bank = mdp1
    rho0, fraction = len(bank) / 1024, 0.4
    got = _terminated_at_reset(env, params, common.StartMixEnv(env, bank, fraction)).mean()
    want = fraction + (1 - fraction) * rho0  # the mix's share plus rho_0's own bad starts in the rest
    assert abs(got - want) < 4 * np.sqrt(want * (1 - want) / 1000), (got, want)


def test_no_mix_is_rho0_and_default_env_unwrapped(mdp1):
    env, params, bank = mdp1
    assert common.training_env(ppo.Config(), env, params) is env  # fraction 0: the env itself
    plain = _terminated_at_reset(env, params, env).mean()
    assert plain < 0.12  # rho_0's own share, nowhere near a mix


def _program(module, config, monkeypatch=None, old=False):
    """The StableHLO text of a short run's whole ``train``: the same text is
    the same program, so bit-identical results from any key."""
    env, params = make("TempoRL-MDP1", full_info=False)
    full, _ = make("TempoRL-MDP1")
    if old:  # the make_train of before the hook: actions mapped onto the Box, nothing else
        monkeypatch.setattr(common, "training_env", lambda cfg, e, p: common.unit_action_env(e, p))
    trainer = module.make_train(config, env, params, eval_env=full)
    return jax.jit(trainer.train).lower(jax.random.PRNGKey(3)).as_text()


SHORT = {
    "ppo": (ppo, ppo.Config(total_timesteps=256, n_steps=32, num_envs=4, batch_size=32, n_epochs=2, eval_every=128,
                            eval_episodes=2, hidden=(8,), normalize_obs=True), {"bad_start_fraction": 0.3}),
    "sac": (sac, sac.Config(total_timesteps=96, num_envs=2, eval_every=48, eval_episodes=2, learning_starts=16,
                            batch_size=8, hidden=(8,), buffer_size=96), {"reward_scale": 2.0}),
}


@pytest.mark.parametrize("algo", list(SHORT))
def test_defaults_are_the_program_of_before(algo, monkeypatch):
    module, cfg, candidate = SHORT[algo]
    monkeypatch.setattr(common, "bad_start_bank", lambda e, p, real=common.bad_start_bank: real(e, p, draws=256))
    today = _program(module, cfg)
    assert _program(module, cfg.replace(**candidate)) != today  # the comparison sees a candidate switched on
    assert _program(module, cfg, monkeypatch, old=True) == today


@pytest.mark.parametrize("module", [ppo, sac])
def test_mix_wraps_training_not_evaluation(module, monkeypatch):  # make_train only: nothing compiles
    env, params = make("TempoRL-MDP1", full_info=False)
    full, _ = make("TempoRL-MDP1")
    seen = {}
    real_bank, real_vector, real_trainer = common.bad_start_bank, common.vector_env, common.make_trainer

    def vector_env(e, p, n):
        seen["train_env"] = e
        return real_vector(e, p, n)

    def make_trainer(config, env_params, eval_env, **kw):
        seen["eval_env"] = eval_env
        return real_trainer(config, env_params, eval_env, **kw)

    monkeypatch.setattr(common, "bad_start_bank", lambda e, p: real_bank(e, p, draws=256))
    monkeypatch.setattr(common, "vector_env", vector_env)
    monkeypatch.setattr(common, "make_trainer", make_trainer)
    module.make_train(module.Config(hidden=(8,), bad_start_fraction=0.5), env, params, eval_env=full)
    assert isinstance(seen["train_env"], common.StartMixEnv) and seen["train_env"].fraction == 0.5
    assert seen["eval_env"] is full  # evaluation from rho_0, unwrapped


@pytest.mark.parametrize("module,field,value", [
    (ppo, "bad_start_fraction", 1.0), (ppo, "bad_start_fraction", -0.1), (sac, "bad_start_fraction", 1.5),
    (sac, "reward_scale", 0.0), (sac, "reward_scale", float("nan")),
])
def test_bad_values_are_one_line_errors(module, field, value):
    with pytest.raises(ValueError, match=field) as e:
        module.Config(**{field: value}).validate()
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("argv,what", [(["--seeds", "3"], "--seeds"), (["--steps", "0"], "--steps"),
                                       (["--units", "nope"], "--units")])
def test_screen_refuses_bad_arguments(argv, what, capsys):
    from experiments.studies import seed_screen

    with pytest.raises(SystemExit) as e:
        seed_screen.main(argv)
    assert e.value.code == 2 and what in capsys.readouterr().err


def test_screen_table_from_unit_files(tmp_path):
    from experiments.studies import seed_screen
    from temporl_jax.runtime.files import write_json

    for name, ratios in (("ppo-g0.9-paper", [1.02, 9.5]), ("ppo-g0.9-mix0.2", [1.03, 1.2])):
        write_json(str(tmp_path / "units" / f"{name}.json"), {
            "unit": name, "settings": seed_screen.UNITS[name][3], "seeds": [100, 101], "env_steps": 36864,
            "ratio": ratios, "verdict": ["succeeds", "fails"], "terminated_final": [0.0, 0.04],
            "evals_with_termination": [0.5, 0.0], "held_out": {"first_step_saved": [0.4, 0.6],
                                                              "episode_survived": [0.3, 0.5]}, "curve": [[1.0]]})
    summary = seed_screen.write_table(str(tmp_path))
    report = (tmp_path / "report.md").read_text()
    assert "| ppo-g0.9-mix0.2 | {'bad_start_fraction': 0.2} | 2 | 36,864 | 1.115 (1.03, 1.20) | 1 | 1 | 1 | 25% | " \
           "0.5 / 0.4 |" in report
    assert [u["unit"] for u in summary["units"]] == ["ppo-g0.9-mix0.2", "ppo-g0.9-paper"]
    assert all("curve" not in u for u in summary["units"])
