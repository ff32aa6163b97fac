"""Trust Region Policy Optimisation (Schulman et al., 2015), hand-written in JAX.

One iteration (``iteration`` in ``make_train``) is sb3-contrib TRPO's
``collect_rollouts`` + ``train`` pair, written for ``jit(vmap(train))``:

1. Rollout: ``n_steps`` steps of ``num_envs`` auto-resetting environments with
   a diagonal Gaussian policy pi(a|s) = N(mu_theta(s), diag(exp(log_std))^2);
   the *unclipped* action is stored (its log-probability is the one the ratio
   needs), the env sees ``clip(a, -1, 1)`` (``onpolicy.rollout_step``, shared
   with PPO).
2. GAE(lambda) (Schulman et al., 2016; ``onpolicy.gae`` in its "next_value"
   truncation mode), truncation done right:
       delta_t = r_t + gamma * (1 - terminated_t) * V(s'_t) - V(s_t)
       A_t     = delta_t + gamma * lambda * (1 - done_t) * A_{t+1}
   with s'_t = info["final_observation"] (the real next state, not the reset
   one), so a time limit bootstraps V(s'_t) and a failure does not.
   ``bootstrap_truncation=False`` uses done_t for both (the paper's setup:
   its done flags did not tell the time limit from failure).
3. Natural-gradient policy step on the whole rollout (N samples):
       L(theta)  = mean_i[ pi_theta(a_i|s_i) / pi_old(a_i|s_i) * A_i ]
       KL(theta) = mean_i[ KL(pi_old(.|s_i) || pi_theta(.|s_i)) ]
       g = grad L(theta_old),   F = hessian KL(theta_old) + damping * I
       s = F^{-1} g             (conjugate gradient, cg_max_steps iterations)
       beta = sqrt(2 * target_kl / (s^T F s))
       theta = theta_old + 0.8^k * beta * s,  smallest k in [0, 10) with
               KL(theta) <= target_kl and L(theta) > L(theta_old);
               theta_old if no k qualifies.
4. Value regression: ``n_critic_updates`` epochs of Adam on
   mean((V(s_i) - R_i)^2) over shuffled minibatches, R_i = A_i + V_old(s_i).

Everything is a fixed-shape ``lax.scan`` / ``fori_loop``: the CG loop always
runs ``cg_max_steps`` iterations (converged iterations become no-ops) and the
line search evaluates all ``line_search_max_iter`` candidates and picks one
with ``jnp.where``, so vmapped seeds run the same program and the same key
gives bit-identical results.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct
from jax.flatten_util import ravel_pytree

from temporl_jax.agents import common
from temporl_jax.agents import normalize as rms_lib
from temporl_jax.agents import networks, onpolicy
from temporl_jax.agents.common import gaussian_log_prob, static_field
from temporl_jax.agents.networks import MLP

# sb3-contrib's conjugate_gradient_solver stops once |r|^2 < 1e-10; here the
# remaining iterations become no-ops instead (fixed trip count under vmap).
CG_RESIDUAL_TOL = 1e-10
# VecNormalize's default clip of normalised observations
CLIP_OBS = 10.0


@struct.dataclass
class Config(common.AgentConfig):
    """TRPO hyperparameters; defaults are sb3-contrib ``TRPO`` defaults.

    SB3 name (default) -> field here:

    - ``n_steps`` (2048): steps per environment per rollout; a rollout is
      ``n_steps * num_envs`` = 12288 transitions with the study's 6 envs.
      TRPO moves the policy by at most ``target_kl`` per rollout, so this
      sets the number of policy updates: 57 in 700k steps with 6 envs
      (342 with SB3's single-env default).
    - ``batch_size`` (128): critic minibatch size.
    - ``gamma`` (0.99): discount (the study uses 0.7, 0.8, 0.9).
    - ``cg_max_steps`` (15): conjugate-gradient iterations (fixed here).
    - ``cg_damping`` (0.1): damping added to the Fisher, F + damping * I.
    - ``line_search_shrinking_factor`` (0.8), ``line_search_max_iter`` (10).
    - ``n_critic_updates`` (10): epochs of critic regression per rollout.
    - ``gae_lambda`` (0.95), ``target_kl`` (0.01),
      ``normalize_advantage`` (True).
    - ``learning_rate``: critic Adam learning rate (eps 1e-5 like SB3's
      ActorCriticPolicy). sb3-contrib's default is 1e-3; the paper states
      Adam with lr 3e-4 for all its runs, so the default here is 3e-4.
    - ``policy_kwargs``: MlpPolicy, separate actor and critic [64, 64] tanh,
      orthogonal init (gains sqrt(2), 0.01 for the mean, 1 for the value),
      state-independent ``log_std`` initialised to 0. No gSDE, no
      sub-sampling (``sub_sampling_factor=1``).
    - ``num_envs`` (6): the study's parallel environments.

    Extras: ``bootstrap_truncation`` (True: bootstrap V(final_observation) at
    the time limit; False reproduces done = terminated or truncated). It is a
    traced leaf (1.0 / 0.0 in ``hparams()``), so an ablation of the two
    treatments vmaps in one jit like any other hyperparameter.
    ``encoder`` ("auto") and ``conv_channels`` ((16, 32)): as PPO's: "mlp"
    is the MLPs on the (flattened) observation, "conv" a small strided conv
    encoder (``networks.ConvEncoder``) in front of actor and critic for an
    image observation (the SHG-FROG trace), "auto" conv for 2-D and 3-D
    observations; an image's ``normalize_obs`` statistics are pooled over
    its pixels (``networks.pooled_statistics``).
    ``bad_start_fraction`` (0.0): the share of training episodes started
    from rho_0's bad part (``common.training_env``); evaluation keeps rho_0.
    ``normalize_obs`` (False): SB3's ``VecNormalize(norm_obs=True)`` in front
    of both networks, running mean / variance in the train state (so in
    checkpoints), normalised values clipped to +-10. Centred inputs let a
    tanh unit switch its output where an input crosses its mean with no bias
    to learn, which the laser MDPs need: the right TOD move flips sign near
    the middle of the raw [0, 1] observation.

    Evaluation chunks (``common.AgentConfig``): the policy only changes once
    per rollout, so a chunk is ``ceil(eval_every / rollout)`` rollouts (one
    rollout of 12288 steps for the study's eval_every = 10k), and
    ``num_chunks = ceil(total_timesteps / steps_per_chunk)``: like SB3's
    ``learn``, training stops at the first rollout boundary at or past
    ``total_timesteps`` (700k -> 57 rollouts, 700,416 steps). ``env_steps``
    in the metrics is the true count.
    """

    # static: shapes and loop lengths
    total_timesteps: int = static_field(700_000)
    num_envs: int = static_field(6)
    n_steps: int = static_field(2048)
    batch_size: int = static_field(128)
    n_critic_updates: int = static_field(10)
    cg_max_steps: int = static_field(15)
    line_search_max_iter: int = static_field(10)
    normalize_advantage: bool = static_field(True)
    hidden: tuple = static_field((64, 64))
    activation: str = static_field("tanh")
    eval_every: int = static_field(10_000)
    eval_episodes: int = static_field(25)
    eval_ood: bool = static_field(False)
    # VecNormalize(norm_obs=True): networks see (obs - mean) / std of running
    # statistics (clipped to +-CLIP_OBS), kept in the train state
    normalize_obs: bool = static_field(False)
    encoder: str = static_field("auto")
    conv_channels: tuple = static_field((16, 32))
    bad_start_fraction: float = static_field(0.0)
    # traced: vmappable hyperparameters (read from TrainState.hparams)
    gamma: float = 0.99
    gae_lambda: float = 0.95
    target_kl: float = 0.01
    cg_damping: float = 0.1
    line_search_shrinking_factor: float = 0.8
    learning_rate: float = 3e-4
    # traced too (as 1.0 / 0.0), so one jit can vmap over both truncation treatments
    bootstrap_truncation: bool = True

    @property
    def steps_per_iteration(self) -> int:
        """One rollout: ``n_steps`` in each of the ``num_envs`` envs."""
        return self.n_steps * self.num_envs

    def validate(self) -> "Config":
        common.check_fields(
            self,
            ints=("total_timesteps", "num_envs", "n_steps", "batch_size", "n_critic_updates",
                  "cg_max_steps", "line_search_max_iter", "eval_every", "eval_episodes"),
            bools=("normalize_advantage", "eval_ood", "normalize_obs", "bootstrap_truncation"),
            positive=("target_kl", "learning_rate"),
            non_negative=("cg_damping",),
            intervals={"gamma": "(0, 1]", "gae_lambda": "[0, 1]",
                       "line_search_shrinking_factor": "(0, 1)"},
        )
        common.check_hidden(self.hidden)
        networks.check_encoder(self)
        common.check_start_mix(self)
        if self.activation not in ("tanh", "relu"):
            raise ValueError(f"activation must be 'tanh' or 'relu', got {self.activation!r}")
        if self.steps_per_iteration % self.batch_size:
            raise ValueError(
                f"batch_size={self.batch_size} must divide the rollout size n_steps * num_envs = "
                f"{self.n_steps} * {self.num_envs} = {self.steps_per_iteration}"
            )
        return self


@struct.dataclass
class TrainState:
    actor_params: Any
    critic_params: Any
    critic_opt_state: Any
    env_state: Any
    obs: jax.Array  # (num_envs, obs_dim), raw (unnormalised)
    obs_rms: rms_lib.RunningMeanStd  # observation statistics (used with normalize_obs)
    key: jax.Array  # typed key
    env_steps: jax.Array  # int32, per seed, all envs together
    hparams: dict


class GaussianActor(nn.Module):
    """mu_theta(s) from an MLP and a state-independent log_std (SB3 DiagGaussian)."""

    action_dim: int
    hidden: Sequence[int] = (64, 64)
    activation: str = "tanh"
    conv_channels: Sequence[int] | None = None  # an image observation: ConvEncoder first
    image_ndim: int = 2

    @nn.compact
    def __call__(self, obs):
        if self.conv_channels is not None:
            obs = networks.ConvEncoder(tuple(self.conv_channels), self.image_ndim)(obs)
        mean = MLP(tuple(self.hidden), self.action_dim, self.activation, out_scale=0.01)(obs)
        log_std = self.param("log_std", nn.initializers.zeros, (self.action_dim,))
        return mean, jnp.broadcast_to(log_std, mean.shape)


def gaussian_kl(mean_p, log_std_p, mean_q, log_std_q):
    """KL(p || q) of diagonal Gaussians, summed over action dimensions."""
    var_ratio = jnp.exp(2.0 * (log_std_p - log_std_q))
    mahal = ((mean_p - mean_q) * jnp.exp(-log_std_q)) ** 2
    return jnp.sum(log_std_q - log_std_p + 0.5 * (var_ratio + mahal) - 0.5, axis=-1)


# ---------------------------------------------------------------- natural gradient
def fisher_vector_product(kl_fn: Callable, theta, v, damping):
    """(F + damping I) v with F = hessian of kl_fn at theta (forward-over-reverse).

    At theta_old the Hessian of KL(pi_old || pi_theta) is the Fisher
    information; jvp-of-grad costs about one extra backward pass and never
    materialises the matrix.
    """
    return jax.jvp(jax.grad(kl_fn), (theta,), (v,))[1] + damping * v


def conjugate_gradient(matvec: Callable, b, num_iters: int, residual_tol: float = CG_RESIDUAL_TOL):
    """Approximately solve A x = b (A symmetric positive definite), x0 = 0.

    Exactly ``num_iters`` iterations of ``lax.fori_loop``; once |r|^2 drops
    below ``residual_tol`` the remaining iterations leave the carry unchanged.
    Returns (x, A x); A x = sum_i alpha_i A p_i is accumulated on the way, so
    the TRPO step size needs no extra Fisher-vector product.
    """

    def body(_, carry):
        x, ax, r, p, rr = carry
        active = rr > residual_tol
        ap = matvec(p)
        alpha = jnp.where(active, rr / jnp.where(active, jnp.vdot(p, ap), 1.0), 0.0)
        x = x + alpha * p
        ax = ax + alpha * ap
        r = r - alpha * ap
        rr_new = jnp.vdot(r, r)
        beta = rr_new / jnp.where(active, rr, 1.0)
        p = jnp.where(active, r + beta * p, p)
        return x, ax, r, p, jnp.where(active, rr_new, rr)

    zeros = jnp.zeros_like(b)
    x, ax, *_ = jax.lax.fori_loop(0, num_iters, body, (zeros, zeros, b, b, jnp.vdot(b, b)))
    return x, ax


def trpo_policy_step(actor_apply: Callable, actor_params, obs, actions, old_log_prob, advantages,
                     target_kl, cg_damping, shrinking_factor, *, cg_iters: int, line_search_iters: int):
    """One TRPO update of the actor on a batch; returns (new_params, diagnostics).

    ``advantages`` are used as given (normalise them before calling).
    """
    theta_old, unravel = ravel_pytree(actor_params)
    mean_old, log_std_old = jax.lax.stop_gradient(actor_apply(actor_params, obs))

    def surrogate_and_kl(theta):
        mean, log_std = actor_apply(unravel(theta), obs)
        ratio = jnp.exp(gaussian_log_prob(actions, mean, log_std) - old_log_prob)
        surrogate = jnp.mean(ratio * advantages)  # L(theta)
        kl = jnp.mean(gaussian_kl(mean_old, log_std_old, mean, log_std))  # KL(pi_old || pi_theta)
        return surrogate, kl

    surrogate_fn = lambda th: surrogate_and_kl(th)[0]
    kl_fn = lambda th: surrogate_and_kl(th)[1]

    surrogate_old, g = jax.value_and_grad(surrogate_fn)(theta_old)
    fvp = lambda v: fisher_vector_product(kl_fn, theta_old, v, cg_damping)
    direction, f_direction = conjugate_gradient(fvp, g, cg_iters)  # s = F^-1 g, F s
    sFs = jnp.vdot(direction, f_direction)
    # beta = sqrt(2 delta / s^T F s): the largest step whose quadratic KL model is delta;
    # a zero gradient gives s = 0, sFs = 0 and no candidate improves, so theta stays.
    full_step = jnp.sqrt(2.0 * target_kl / jnp.maximum(sFs, 1e-30)) * direction

    coeffs = shrinking_factor ** jnp.arange(line_search_iters, dtype=jnp.float32)
    cand_surr, cand_kl = jax.vmap(lambda c: surrogate_and_kl(theta_old + c * full_step))(coeffs)
    ok = (cand_kl <= target_kl) & (cand_surr > surrogate_old) & jnp.isfinite(cand_surr) & jnp.isfinite(cand_kl)
    first = jnp.argmax(ok)  # the largest accepted step (backtracking order)
    accepted = jnp.any(ok)
    theta_new = jnp.where(accepted, theta_old + coeffs[first] * full_step, theta_old)
    diagnostics = {
        "kl": jnp.where(accepted, cand_kl[first], 0.0),
        "surrogate_gain": jnp.where(accepted, cand_surr[first] - surrogate_old, 0.0),
        "line_search_accepted": accepted.astype(jnp.float32),
        "step_coef": jnp.where(accepted, coeffs[first], 0.0),
    }
    return unravel(theta_new), diagnostics


# ---------------------------------------------------------------- training loop
def make_train(config: Config, env, env_params, *, eval_env=None) -> common.Trainer:
    """Build the Trainer (see ``temporl_jax.agents``).

    ``eval_env`` (optional, default ``env``) evaluates with a different env
    object on the same ``env_params``: e.g. train on
    ``make("TempoRL-MDP2", full_info=False)`` (skips the L1 the reward does
    not need: about 2x faster steps) and evaluate on the full-info env.
    """
    config.validate()
    eval_env = env if eval_env is None else eval_env
    # any gymnax env with a Box action space: the policy acts in [-1, 1]^n, mapped
    # onto other bounds (Pendulum-v1's [-2, 2]); the laser MDPs' pass as they are
    env, eval_env = common.training_env(config, env, env_params), common.unit_action_env(eval_env, env_params)
    obs_shape = networks.obs_shape(env, env_params)
    action_dim = env.action_space(env_params).shape[0]
    encoder = networks.resolve_encoder(config.encoder, obs_shape)
    if encoder == "conv":
        actor = GaussianActor(action_dim, tuple(config.hidden), config.activation, tuple(config.conv_channels),
                              len(obs_shape))
        critic, _ = networks.network("conv", obs_shape, config.conv_channels, config.hidden, 1,
                                     config.activation, 1.0)
        net_input = lambda x: x
    else:  # a vector observation as it is (today's networks), anything else flattened
        actor = GaussianActor(action_dim, tuple(config.hidden), config.activation)
        critic = MLP(tuple(config.hidden), 1, config.activation, out_scale=1.0)
        net_input = lambda x: networks.flatten_obs(x, obs_shape)
    actor_apply = lambda params, obs: actor.apply(params, net_input(obs))
    rms_batch = lambda obs: networks.rms_batch(obs, obs_shape)
    n_steps, rollout_size = config.n_steps, config.steps_per_iteration
    n_minibatches = rollout_size // config.batch_size
    env_reset, env_step = common.vector_env(env, env_params, config.num_envs)

    def value(params, obs):
        return critic.apply(params, net_input(obs))[..., 0]

    def obs_input(rms, obs):
        return rms_lib.normalize(rms, obs, CLIP_OBS) if config.normalize_obs else obs

    def make_critic_tx(hp):  # built from the traced lr so vmapping over it needs no recompile
        return optax.adam(hp["learning_rate"], eps=1e-5)

    def init(key, hp) -> TrainState:
        key, k_actor, k_critic, k_env = jax.random.split(key, 4)
        dummy = net_input(jnp.zeros(obs_shape, jnp.float32))
        actor_params = actor.init(k_actor, dummy)
        critic_params = critic.init(k_critic, dummy)
        obs, env_state = env_reset(k_env)
        return TrainState(
            actor_params=actor_params,
            critic_params=critic_params,
            critic_opt_state=make_critic_tx(hp).init(critic_params),
            env_state=env_state,
            obs=obs,
            obs_rms=rms_lib.init_observations(rms_batch(obs), config.normalize_obs),
            key=key,
            env_steps=jnp.zeros((), jnp.int32),
            hparams=hp,
        )

    # the "next_value" truncation mode: the steps store s'_t, GAE reads V(s'_t) (agents.onpolicy)
    pieces = onpolicy.Collector(env_step=env_step, policy=actor_apply, value=value,
                                obs_input=lambda rms, obs, hp: obs_input(rms, obs), rms_batch=rms_batch,
                                normalize_obs=config.normalize_obs, normalize_reward=False,
                                truncation="next_value")

    def rollout(state: TrainState, key):
        def step(carry, k):
            k_act, k_env = jax.random.split(k)
            return onpolicy.rollout_step(pieces, state.actor_params, state.hparams, carry, k_act, k_env)

        carry, batch = jax.lax.scan(step, onpolicy.Carry(state.env_state, state.obs, state.obs_rms),
                                    jax.random.split(key, n_steps))
        return carry.env_state, carry.obs, carry.obs_rms, batch  # batch leaves: (n_steps, num_envs, ...)

    def critic_update(params, opt_state, obs, returns, hp, key):
        tx = make_critic_tx(hp)

        def loss_fn(p, o, ret):
            return jnp.mean((value(p, o) - ret) ** 2)

        def minibatch(carry, idx):
            p, s = carry
            loss, grads = jax.value_and_grad(loss_fn)(p, obs[idx], returns[idx])
            updates, s = tx.update(grads, s, p)
            return (optax.apply_updates(p, updates), s), loss

        def epoch(carry, k):
            # shuffle by argsort of random bits (a uniform permutation up to rare ties; far
            # cheaper to compile than random.permutation's repeated sorts)
            perm = jnp.argsort(jax.random.bits(k, (rollout_size,)))
            return jax.lax.scan(minibatch, carry, perm.reshape(n_minibatches, config.batch_size))

        (params, opt_state), losses = jax.lax.scan(
            epoch, (params, opt_state), jax.random.split(key, config.n_critic_updates)
        )
        return params, opt_state, losses.mean()

    def iteration(state: TrainState, _):
        hp = state.hparams
        key, k_roll, k_critic = jax.random.split(state.key, 3)
        env_state, obs, obs_rms, batch = rollout(state, k_roll)

        values = value(state.critic_params, batch.obs)
        next_values = value(state.critic_params, batch.final_obs)
        advantages, returns = onpolicy.gae(
            batch.reward, values, next_values, batch.terminated, batch.truncated,
            hp["gamma"], hp["gae_lambda"], hp["bootstrap_truncation"], truncation="next_value",
        )

        flat = lambda x: onpolicy.flatten_rollout(x, rollout_size)
        b_obs, b_act, b_logp = flat(batch.obs), flat(batch.action), flat(batch.log_prob)
        b_adv, b_ret = flat(advantages), flat(returns)
        if config.normalize_advantage:
            b_adv = (b_adv - b_adv.mean()) / (b_adv.std() + 1e-8)

        actor_params, diag = trpo_policy_step(
            actor_apply, state.actor_params, b_obs, b_act, b_logp, b_adv,
            hp["target_kl"], hp["cg_damping"], hp["line_search_shrinking_factor"],
            cg_iters=config.cg_max_steps, line_search_iters=config.line_search_max_iter,
        )
        critic_params, opt_state, value_loss = critic_update(
            state.critic_params, state.critic_opt_state, b_obs, b_ret, hp, k_critic
        )
        diag = dict(diag, value_loss=value_loss, train_reward=batch.raw_reward.mean(),
                    policy_std=jnp.exp(actor_params["params"]["log_std"]).mean())
        state = state.replace(
            actor_params=actor_params, critic_params=critic_params, critic_opt_state=opt_state,
            env_state=env_state, obs=obs, obs_rms=obs_rms, key=key,
            env_steps=state.env_steps + rollout_size,
        )
        return state, diag

    def summarize(state: TrainState, diag):
        return {k: v.mean() for k, v in diag.items()}  # means over the chunk's rollouts

    def act(state: TrainState, obs):
        mean, _ = actor_apply(state.actor_params, obs_input(state.obs_rms, obs))
        return jnp.clip(mean, -1.0, 1.0)

    return common.make_trainer(config, env_params, eval_env, init=init, iteration=iteration,
                               summarize=summarize, act=act)
