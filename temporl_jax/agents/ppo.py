"""Proximal Policy Optimisation (Schulman et al., 2017), Stable-Baselines3 flavour.

One file, PureJaxRL structure: a rollout of ``n_steps`` steps in ``num_envs``
parallel environments is a ``lax.scan`` of ``onpolicy.rollout_step``; GAE
is a reverse ``lax.scan`` (``onpolicy.gae``); the update is ``n_epochs``
scans over shuffled minibatches; ``train`` scans ``train_chunk`` so
``jax.jit(jax.vmap(trainer.train))(keys)`` trains several seeds (or
hyperparameters: every numeric hyperparameter is read from
``state.hparams``) in one compiled program.

The defaults reproduce SB3's ``PPO("MlpPolicy", env)`` (what the paper ran):

    pi(a|s) = N(mu_theta(s), diag(exp(log_std))^2),   log_std state-independent
    r_t(theta) = pi_theta(a_t|s_t) / pi_old(a_t|s_t)
    L_clip = E[min(r_t A_t, clip(r_t, 1-eps, 1+eps) A_t)]
    L = -L_clip + vf_coef * E[(V(s_t) - R_t)^2] - ent_coef * E[H(pi(.|s_t))]

with GAE(lambda) advantages (``agents.onpolicy``, shared with TRPO)

    delta_t = r_t + gamma (1 - d_t) V(s_{t+1}) - V(s_t)
    A_t     = delta_t + gamma lambda (1 - d_t) A_{t+1},     R_t = A_t + V(s_t)

Time limits (the laser MDPs only end by a time limit unless the pulse
breaks) are handled as in modern SB3 (onpolicy's "reward" truncation mode):
at a step that is truncated but not terminated the episode boundary still
cuts the GAE recursion (d_t = 1), but the reward is augmented by gamma
V(s_final) (``info["final_observation"]``, the real next state that gymnax's
auto-reset replaced), so the value target is the infinite-horizon one.
``bootstrap_truncation=False`` treats the time limit as a failure (d_t =
terminated or truncated, no bootstrap), which is what the paper's SB3 setup
did.

Chunking (``common.AgentConfig``): a rollout is ``n_steps * num_envs``
environment steps (12288 with the defaults) and cannot be split, so
``train_chunk`` runs ``ceil(eval_every / rollout)`` whole rollouts (the fewest
covering ``eval_every``) and then evaluates; ``num_chunks = ceil(total_timesteps
/ steps_per_chunk)``, so training stops at the first rollout boundary at or
beyond ``total_timesteps``, as SB3's ``learn`` does (700k -> 57 rollouts,
700,416 steps). ``metrics["env_steps"]`` reports the true cumulative count.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from temporl_jax.agents import common
from temporl_jax.agents import normalize as rms_lib
from temporl_jax.agents import networks, onpolicy
from temporl_jax.agents.common import gaussian_log_prob, static_field
from temporl_jax.agents.networks import MLP


@struct.dataclass
class Config(common.AgentConfig):
    """PPO configuration; defaults are SB3 ``PPO`` defaults (SB3 names in brackets).

    Static (shapes / loop lengths / switches):
      total_timesteps   700_000   env steps per seed (paper budget) [learn(total_timesteps)]
      num_envs          6         parallel envs; the published runs used 6 [n_envs]
      n_steps           2048      steps per env per rollout [n_steps]
      batch_size        64        minibatch size; must divide n_steps*num_envs [batch_size]
      n_epochs          10        passes over each rollout [n_epochs]
      eval_every        10_000    env steps between evaluations (rounded up to whole
                                  rollouts, see the module docstring) [EvalCallback eval_freq]
      eval_episodes     25        deterministic evaluation episodes [n_eval_episodes]
      eval_ood          False     also evaluate from Sigma_test = 50 Sigma (``ood_*`` metrics)
      hidden            (64, 64)  tanh MLP, separate actor and critic [net_arch=dict(pi=.., vf=..)]
      clip_value_loss   False     SB3 clip_range_vf=None (unclipped value loss)
      normalize_advantage True    per minibatch [normalize_advantage]
      normalize_obs     False     VecNormalize(norm_obs); the paper used none
      normalize_reward  False     VecNormalize(norm_reward): reward / std(discounted return)
      encoder           "auto"    "mlp": the MLPs on the observation (flattened when it is
                                  not a vector); "conv": a small strided conv encoder
                                  (``networks.ConvEncoder``) in front of each MLP, for an image
                                  (H, W) such as the SHG-FROG trace; "auto": conv for 2-D and
                                  3-D observations, mlp otherwise (vector runs unchanged).
                                  With an image, normalize_obs keeps one mean / variance over
                                  all pixels (``networks.pooled_statistics``)
      conv_channels     (16, 32)  output channels of the conv layers (``networks.CONV_LAYERS``)
      bad_start_fraction 0.0      share of training episodes started from rho_0's bad part (starts
                                  past the termination limit; ``common.training_env``); 0: rho_0

    Traced (``hparams()``, vmappable):
      learning_rate 3e-4 [learning_rate, constant]; anneal_lr False (True: SB3's linear
      schedule lr * (1 - env_steps / total_timesteps), 1.0 / 0.0 in hparams()); gamma 0.99 [gamma] (the study
      uses 0.7-0.9); gae_lambda 0.95 [gae_lambda]; clip_range 0.2 [clip_range];
      clip_range_vf 0.2 (used only with clip_value_loss) [clip_range_vf];
      ent_coef 0.0 [ent_coef]; vf_coef 0.5 [vf_coef]; max_grad_norm 0.5
      [max_grad_norm]; target_kl inf (SB3 None: no early stop; else the rollout's
      update stops at the first minibatch whose approx KL exceeds 1.5 target_kl)
      [target_kl]; log_std_init 0.0 [policy_kwargs log_std_init]; adam_eps 1e-5
      (SB3 sets torch Adam eps=1e-5 for on-policy policies); clip_obs 10.0,
      clip_reward 10.0 [VecNormalize clip_obs, clip_reward]; bootstrap_truncation True
      (V(final obs) at time limits; False = the paper's done flags; 1.0 / 0.0 in hparams()).
    """

    total_timesteps: int = static_field(700_000)
    num_envs: int = static_field(6)
    n_steps: int = static_field(2048)
    batch_size: int = static_field(64)
    n_epochs: int = static_field(10)
    eval_every: int = static_field(10_000)
    eval_episodes: int = static_field(25)
    eval_ood: bool = static_field(False)
    hidden: tuple = static_field((64, 64))
    clip_value_loss: bool = static_field(False)
    normalize_advantage: bool = static_field(True)
    normalize_obs: bool = static_field(False)
    normalize_reward: bool = static_field(False)
    encoder: str = static_field("auto")
    conv_channels: tuple = static_field((16, 32))
    bad_start_fraction: float = static_field(0.0)

    learning_rate: float = 3e-4
    anneal_lr: bool = False
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    clip_range_vf: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    target_kl: float = float("inf")
    log_std_init: float = 0.0
    adam_eps: float = 1e-5
    clip_obs: float = 10.0
    clip_reward: float = 10.0
    # traced too (1.0 / 0.0 in hparams(), as in TRPO): an ablation of the two
    # truncation treatments vmaps in one jit like any other hyperparameter
    bootstrap_truncation: bool = True

    # -- derived sizes -------------------------------------------------------
    @property
    def steps_per_iteration(self) -> int:
        """One rollout: ``n_steps`` in each of the ``num_envs`` envs."""
        return self.n_steps * self.num_envs

    @property
    def num_minibatches(self) -> int:
        return self.steps_per_iteration // self.batch_size

    def validate(self) -> "Config":
        common.check_fields(
            self,
            ints=("total_timesteps", "num_envs", "n_steps", "batch_size", "n_epochs",
                  "eval_every", "eval_episodes"),
            bools=("eval_ood", "clip_value_loss", "normalize_advantage", "normalize_obs",
                   "normalize_reward", "anneal_lr", "bootstrap_truncation"),
            positive=("learning_rate", "clip_range", "clip_range_vf", "max_grad_norm",
                      "adam_eps", "clip_obs", "clip_reward"),
            non_negative=("ent_coef", "vf_coef"),
            finite=("log_std_init",),
            positive_or_inf=("target_kl",),  # inf: no early stop, SB3's None
            intervals={"gamma": "(0, 1]", "gae_lambda": "[0, 1]"},
        )
        common.check_hidden(self.hidden)
        networks.check_encoder(self)
        common.check_start_mix(self)
        if self.steps_per_iteration % self.batch_size:
            raise ValueError(
                f"batch_size={self.batch_size} must divide the rollout size "
                f"n_steps * num_envs = {self.n_steps} * {self.num_envs} = {self.steps_per_iteration}"
            )
        if self.normalize_advantage and self.batch_size < 2:
            raise ValueError(
                f"batch_size must be >= 2 with normalize_advantage=True, got {self.batch_size}"
            )
        return self


class TrainState(struct.PyTreeNode):
    params: Any  # {"actor": ..., "critic": ..., "log_std": (act_dim,)}
    opt_state: Any
    env_state: Any  # batched over num_envs
    obs: jax.Array  # raw (unnormalised) current observations, (num_envs, obs_dim)
    obs_rms: rms_lib.RunningMeanStd
    ret_rms: rms_lib.RunningMeanStd  # std of the discounted return, for reward scaling
    ret: jax.Array  # (num_envs,) running discounted return feeding ret_rms
    key: jax.Array
    env_steps: jax.Array  # int32, cumulative per seed
    hparams: dict


def gaussian_entropy(log_std):
    return jnp.sum(log_std + 0.5 * (1.0 + common.LOG_2PI), axis=-1)


def make_train(config: Config, env, env_params, *, eval_env=None) -> common.Trainer:
    """Build the Trainer (see ``temporl_jax.agents``). ``eval_env`` (default
    ``env``) evaluates with another env object on the same ``env_params``,
    e.g. the full-info twin of a lean training env (``env.lean()``)."""
    config.validate()
    eval_env = env if eval_env is None else eval_env
    # any gymnax env with a Box action space: the policy acts in [-1, 1]^n, mapped
    # onto other bounds (Pendulum-v1's [-2, 2]); the laser MDPs' pass as they are
    env, eval_env = common.training_env(config, env, env_params), common.unit_action_env(eval_env, env_params)
    _, act_dim = common.env_dims(env, env_params)
    shape = networks.obs_shape(env, env_params)
    encoder = networks.resolve_encoder(config.encoder, shape)
    num_envs, n_steps, rollout_size = config.num_envs, config.n_steps, config.steps_per_iteration
    if encoder == "mlp" and len(shape) == 1:  # the vector observation: today's networks, exactly
        actor = MLP(hidden=tuple(config.hidden), out=act_dim, activation="tanh", out_scale=0.01)
        critic = MLP(hidden=tuple(config.hidden), out=1, activation="tanh", out_scale=1.0)
        net_input = lambda x: x
    else:
        actor, net_input = networks.network(encoder, shape, config.conv_channels, config.hidden, act_dim,
                                            "tanh", 0.01)
        critic, _ = networks.network(encoder, shape, config.conv_channels, config.hidden, 1, "tanh", 1.0)
    rms_batch = lambda obs: networks.rms_batch(obs, shape)
    env_reset, env_step = common.vector_env(env, env_params, num_envs)

    def make_optimizer(hp):
        # Built from the traced hparams at every use: vmapping over learning
        # rates needs no recompilation, and the state layout is the same.
        return optax.chain(
            optax.clip_by_global_norm(hp["max_grad_norm"]),
            optax.adam(hp["learning_rate"], eps=hp["adam_eps"]),
        )

    def policy(params, x):
        """(mean, log_std) of the Gaussian at network input x."""
        return actor.apply(params["actor"], net_input(x)), params["log_std"]

    def value_fn(params, x):
        return critic.apply(params["critic"], net_input(x))[..., 0]

    def obs_input(rms, obs, hp):
        if not config.normalize_obs:
            return obs
        return rms_lib.normalize(rms, obs, hp["clip_obs"])

    # -- init ------------------------------------------------------------------
    def init(key, hp) -> TrainState:
        key, k_actor, k_critic, k_reset = jax.random.split(key, 4)
        dummy = net_input(jnp.zeros((1,) + shape, jnp.float32))
        params = {
            "actor": actor.init(k_actor, dummy),
            "critic": critic.init(k_critic, dummy),
            "log_std": jnp.full((act_dim,), 1.0, jnp.float32) * hp["log_std_init"],
        }
        obs, env_state = env_reset(k_reset)
        return TrainState(
            params=params,
            opt_state=make_optimizer(hp).init(params),
            env_state=env_state,
            obs=obs,
            obs_rms=rms_lib.init_observations(rms_batch(obs), config.normalize_obs),
            ret_rms=rms_lib.init(()),
            ret=jnp.zeros((num_envs,), jnp.float32),
            key=key,
            env_steps=jnp.zeros((), jnp.int32),
            hparams=hp,
        )

    # -- rollout -----------------------------------------------------------------
    # the "reward" truncation mode: gamma V(s_final) is folded into a time
    # limit's reward as the step is collected (see agents.onpolicy)
    pieces = onpolicy.Collector(env_step=env_step, policy=policy, value=value_fn, obs_input=obs_input,
                                rms_batch=rms_batch, normalize_obs=config.normalize_obs,
                                normalize_reward=config.normalize_reward, truncation="reward")

    def rollout_step(state: TrainState, _):
        key, k_act, k_env = jax.random.split(state.key, 3)
        carry = onpolicy.Carry(state.env_state, state.obs, state.obs_rms, state.ret_rms, state.ret)
        carry, transition = onpolicy.rollout_step(pieces, state.params, state.hparams, carry, k_act, k_env)
        state = state.replace(**carry._asdict(), key=key, env_steps=state.env_steps + num_envs)
        return state, transition

    # -- update ------------------------------------------------------------------
    def loss_fn(params, mb, hp):
        mean, log_std = policy(params, mb["obs"])
        log_prob = gaussian_log_prob(mb["action"], mean, log_std)
        value = value_fn(params, mb["obs"])
        adv = mb["advantage"]
        if config.normalize_advantage:  # torch .std() is the unbiased one
            adv = (adv - adv.mean()) / (jnp.std(adv, ddof=1) + 1e-8)
        log_ratio = log_prob - mb["log_prob"]
        ratio = jnp.exp(log_ratio)
        eps = hp["clip_range"]
        pg_loss = -jnp.mean(jnp.minimum(adv * ratio, adv * jnp.clip(ratio, 1.0 - eps, 1.0 + eps)))
        if config.clip_value_loss:
            # SB3 form: clip the prediction around the old value (no max with
            # the unclipped loss, unlike OpenAI baselines).
            value = mb["value"] + jnp.clip(value - mb["value"], -hp["clip_range_vf"], hp["clip_range_vf"])
        v_loss = jnp.mean((mb["return"] - value) ** 2)
        entropy = jnp.mean(gaussian_entropy(log_std))
        loss = pg_loss + hp["vf_coef"] * v_loss - hp["ent_coef"] * entropy
        diag = {
            "pg_loss": pg_loss,
            "v_loss": v_loss,
            "entropy": entropy,
            "approx_kl": jnp.mean((ratio - 1.0) - log_ratio),
            "clip_fraction": jnp.mean((jnp.abs(ratio - 1.0) > eps).astype(jnp.float32)),
        }
        return loss, diag

    def update_minibatch(carry, mb):
        params, opt_state, hp, go = carry
        grads, diag = jax.grad(loss_fn, has_aux=True)(params, mb, hp)
        # SB3 target_kl: once the KL measured on a minibatch (before its step)
        # exceeds 1.5 target_kl, no further step on this rollout. A fixed-length
        # scan cannot break, so the remaining steps are computed and discarded.
        go = go & (diag["approx_kl"] <= 1.5 * hp["target_kl"])
        updates, new_opt_state = make_optimizer(hp).update(grads, opt_state, params)
        new_params = optax.apply_updates(params, updates)
        keep = lambda new, old: jnp.where(go, new, old)
        params = jax.tree.map(keep, new_params, params)
        opt_state = jax.tree.map(keep, new_opt_state, opt_state)
        diag["updated"] = go.astype(jnp.float32)
        return (params, opt_state, hp, go), diag

    def update_epoch(carry, key, batch):
        perm = jax.random.permutation(key, rollout_size)
        mbs = jax.tree.map(
            lambda x: x[perm].reshape((config.num_minibatches, config.batch_size) + x.shape[1:]), batch
        )
        return jax.lax.scan(update_minibatch, carry, mbs)

    def rollout_and_update(state: TrainState, _):
        hp = state.hparams
        state, traj = jax.lax.scan(rollout_step, state, None, length=n_steps)
        last_value = value_fn(state.params, obs_input(state.obs_rms, state.obs, hp))
        advantages, returns = onpolicy.gae(
            traj.reward, traj.value, onpolicy.trajectory_next_values(traj.value, last_value),
            traj.terminated, traj.truncated, hp["gamma"], hp["gae_lambda"], hp["bootstrap_truncation"],
            truncation="reward",
        )
        flat = lambda x: onpolicy.flatten_rollout(x, rollout_size)
        batch = {
            "obs": flat(traj.obs), "action": flat(traj.action), "log_prob": flat(traj.log_prob),
            "value": flat(traj.value), "advantage": flat(advantages), "return": flat(returns),
        }
        key, k_perm = jax.random.split(state.key)
        # SB3 linear schedule lr * progress_remaining (rl-zoo's "lin_<lr>"),
        # progress counted after this rollout, floored at 0 for the overshoot
        # of the last rollout; anneal_lr = 0 keeps SB3's constant default.
        remaining = 1.0 - state.env_steps.astype(jnp.float32) / config.total_timesteps
        lr = hp["learning_rate"] * jnp.maximum(1.0 - hp["anneal_lr"] * (1.0 - remaining), 0.0)
        (params, opt_state, _, _), diag = jax.lax.scan(
            lambda c, k: update_epoch(c, k, batch),
            (state.params, state.opt_state, {**hp, "learning_rate": lr}, jnp.ones((), bool)),
            jax.random.split(k_perm, config.n_epochs),
        )
        # losses averaged over the minibatch steps actually taken (all of them
        # without target_kl); "updated" is the fraction taken
        w = diag.pop("updated")
        diag = jax.tree.map(lambda x: jnp.sum(x * w) / jnp.maximum(jnp.sum(w), 1.0), diag)
        diag["update_fraction"] = jnp.mean(w)
        diag["learning_rate"] = lr
        y, v = batch["return"], batch["value"]
        diag["explained_variance"] = 1.0 - jnp.var(y - v) / (jnp.var(y) + 1e-8)
        diag["std"] = jnp.mean(jnp.exp(params["log_std"]))
        diag["train_reward"] = jnp.mean(traj.raw_reward)
        diag["train_episodes"] = jnp.sum((traj.terminated | traj.truncated).astype(jnp.float32))
        return state.replace(params=params, opt_state=opt_state, key=key), diag

    def summarize(state: TrainState, diag):
        # means over the chunk's rollouts; episodes ended are summed
        diag = jax.tree.map(jnp.mean, diag)
        diag["train_episodes"] = diag["train_episodes"] * config.iterations_per_chunk
        return diag

    def act(state: TrainState, obs):
        """Deterministic action: clip(mean, -1, 1), as SB3's predict(deterministic=True)."""
        x = obs_input(state.obs_rms, obs, state.hparams)
        return jnp.clip(policy(state.params, x)[0], -1.0, 1.0)

    return common.make_trainer(config, env_params, eval_env, init=init, iteration=rollout_and_update,
                               summarize=summarize, act=act)
