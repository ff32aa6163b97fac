"""A tiny algorithm that follows the agent contract exactly (for runner tests).

One-step REINFORCE with a Gaussian policy around a small MLP mean on the
probe envs: each iteration steps ``num_envs`` environments once with
``mean(obs) + noise_std * eps`` and ascends ``mean(reward * log pi(a|s))``
with Adam. It learns PointProbe a little, which is all the runner tests need;
what matters is that its TrainState looks like a real agent's: flax params,
an optax state, observation-normalisation statistics, a small replay buffer,
a typed RNG key and environment states, all carried between chunks.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from temporl_jax.agents.common import check_interval, check_positive
from temporl_jax.agents.evaluate import evaluate
from temporl_jax.agents.networks import MLP


@struct.dataclass
class Config:
    total_timesteps: int = struct.field(pytree_node=False, default=256)
    num_envs: int = struct.field(pytree_node=False, default=4)
    eval_every: int = struct.field(pytree_node=False, default=64)
    eval_episodes: int = struct.field(pytree_node=False, default=4)
    hidden: tuple = struct.field(pytree_node=False, default=(8,))
    buffer_size: int = struct.field(pytree_node=False, default=32)
    learning_rate: float = 1e-2
    noise_std: float = 0.3
    gamma: float = 0.9  # unused by the one-step update; here to mirror real configs

    def validate(self):
        for name in ("total_timesteps", "num_envs", "eval_every", "eval_episodes", "buffer_size"):
            check_positive(name, getattr(self, name), integer=True)
        check_positive("learning_rate", self.learning_rate)
        check_positive("noise_std", self.noise_std)
        check_interval("gamma", self.gamma, "(0, 1]")
        if self.eval_every % self.num_envs:
            raise ValueError(
                f"eval_every must be a multiple of num_envs={self.num_envs}, got {self.eval_every}"
            )
        if self.total_timesteps % self.eval_every:
            raise ValueError(
                f"total_timesteps must be a multiple of eval_every={self.eval_every}, "
                f"got {self.total_timesteps}"
            )

    @property
    def steps_per_chunk(self) -> int:
        return self.eval_every

    @property
    def num_chunks(self) -> int:
        return self.total_timesteps // self.eval_every

    def hparams(self):
        return {"learning_rate": self.learning_rate, "noise_std": self.noise_std, "gamma": self.gamma}


@struct.dataclass
class Buffer:
    obs: jax.Array  # (buffer_size, obs_dim)
    reward: jax.Array  # (buffer_size,)
    ptr: jax.Array


@struct.dataclass
class TrainState:
    params: Any
    opt_state: Any
    obs_mean: jax.Array
    obs_count: jax.Array
    buffer: Buffer
    env_state: Any
    obs: jax.Array
    key: jax.Array  # typed key (jax.random.key)
    env_steps: jax.Array
    hparams: Any


class Trainer(NamedTuple):
    init: Any
    train_chunk: Any
    num_chunks: int
    train: Any
    act: Any


def make_train(config: Config, env, env_params, *, eval_env=None) -> Trainer:
    config.validate()
    eval_env = env if eval_env is None else eval_env
    act_dim = env.action_space(env_params).shape[0]
    obs_dim = env.observation_space(env_params).shape[0]
    net = MLP(hidden=tuple(config.hidden), out=act_dim, out_scale=0.01)
    iters = config.eval_every // config.num_envs

    def mean_action(params, obs_mean, obs):
        return net.apply(params, obs - obs_mean)

    def init(key, hparams=None):
        hp = config.hparams() if hparams is None else hparams
        hp = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), hp)
        if not jnp.issubdtype(jnp.asarray(key).dtype, jax.dtypes.prng_key):
            key = jax.random.wrap_key_data(key)
        key, k_net, k_env = jax.random.split(key, 3)
        params = net.init(k_net, jnp.zeros((obs_dim,), jnp.float32))
        opt_state = optax.adam(hp["learning_rate"]).init(params)
        obs, env_state = jax.vmap(env.reset, in_axes=(0, None))(
            jax.random.split(k_env, config.num_envs), env_params
        )
        buf = Buffer(
            obs=jnp.zeros((config.buffer_size, obs_dim), jnp.float32),
            reward=jnp.zeros((config.buffer_size,), jnp.float32),
            ptr=jnp.zeros((), jnp.int32),
        )
        return TrainState(
            params=params,
            opt_state=opt_state,
            obs_mean=jnp.zeros((obs_dim,), jnp.float32),
            obs_count=jnp.zeros((), jnp.float32),
            buffer=buf,
            env_state=env_state,
            obs=obs,
            key=key,
            env_steps=jnp.zeros((), jnp.int32),
            hparams=hp,
        )

    def iteration(state, _):
        hp = state.hparams
        key, k_eps, k_step = jax.random.split(state.key, 3)
        eps = jax.random.normal(k_eps, (config.num_envs, act_dim))
        mu = jax.vmap(mean_action, in_axes=(None, None, 0))(state.params, state.obs_mean, state.obs)
        action = jnp.clip(mu + hp["noise_std"] * eps, -1.0, 1.0)
        obs2, env_state, reward, _, _, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            jax.random.split(k_step, config.num_envs), state.env_state, action, env_params
        )

        def loss_fn(params):
            m = jax.vmap(mean_action, in_axes=(None, None, 0))(params, state.obs_mean, state.obs)
            logp = -0.5 * jnp.sum(((action - m) / hp["noise_std"]) ** 2, -1)
            adv = reward - reward.mean()
            return -jnp.mean(jax.lax.stop_gradient(adv) * logp)

        loss, grads = jax.value_and_grad(loss_fn)(state.params)
        tx = optax.adam(hp["learning_rate"])  # traced lr: vmappable
        updates, opt_state = tx.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        count = state.obs_count + config.num_envs
        obs_mean = state.obs_mean + jnp.sum(state.obs - state.obs_mean, 0) / count
        idx = (state.buffer.ptr + jnp.arange(config.num_envs)) % config.buffer_size
        buf = Buffer(
            obs=state.buffer.obs.at[idx].set(state.obs),
            reward=state.buffer.reward.at[idx].set(reward),
            ptr=(state.buffer.ptr + config.num_envs) % config.buffer_size,
        )
        new = state.replace(
            params=params, opt_state=opt_state, obs_mean=obs_mean, obs_count=count,
            buffer=buf, env_state=env_state, obs=obs2, key=key,
            env_steps=state.env_steps + config.num_envs,
        )
        return new, loss

    def act(state, obs):
        return jnp.tanh(mean_action(state.params, state.obs_mean, obs))

    def train_chunk(state):
        state, losses = jax.lax.scan(iteration, state, None, length=iters)
        key, k_eval = jax.random.split(state.key)
        state = state.replace(key=key)
        metrics = evaluate(eval_env, env_params, lambda o: act(state, o), k_eval, config.eval_episodes)
        metrics["env_steps"] = state.env_steps
        metrics["loss"] = losses.mean()
        return state, metrics

    num_chunks = config.num_chunks

    def train(key, hparams=None):
        state = init(key, hparams)
        return jax.lax.scan(lambda s, _: train_chunk(s), state, None, length=num_chunks)

    return Trainer(init=init, train_chunk=train_chunk, num_chunks=num_chunks, train=train, act=act)
