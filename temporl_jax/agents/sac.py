"""Soft Actor-Critic (Haarnoja et al. 2018, with the learned temperature of "SAC: Algorithms and Applications"),
written out by hand, on device.

One file, SB3-compatible defaults, the whole loop in ``lax.scan``:

    collect:  a_t ~ pi(.|s_t) (uniform random before ``learning_starts``) in
              ``num_envs`` parallel envs; store (s, a, r, s', terminated) with
              s' the TRUE next observation (``info["final_observation"]``).
    critic:   y = r + gamma (1 - terminated) (min_i Qtarg_i(s', a') - alpha log pi(a'|s')),
              a' ~ pi(.|s')                      (bootstrap through truncation)
              L_Q = 1/2 sum_i mean (Q_i(s, a) - y)^2
    actor:    L_pi = mean(alpha log pi(a~|s) - min_i Q_i(s, a~)),  a~ ~ pi(.|s)
    alpha:    L_alpha = -mean(log alpha (log pi(a~|s) + target_entropy))
    target:   Qtarg <- tau Q + (1 - tau) Qtarg        (every gradient step)

The policy is a tanh-squashed Gaussian, a = tanh(u), u ~ N(mu, sigma), whose
density needs the change-of-variables correction

    log pi(a|s) = sum_j [log N(u_j; mu_j, sigma_j) - log(1 - tanh(u_j)^2)],
    log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))     (stable for large |u|)

One gradient step follows SB3's ``SAC.train`` order exactly: a~ and log pi are computed once with the current
actor, alpha is stepped from them, the critics are stepped, and the actor is stepped against the *updated* critics
using the same a~ (``jax.vjp`` keeps the actor's forward pass so it is not recomputed). alpha in the critic target
and actor loss is the value before its own step, as in SB3.

Cost: a gradient step is 16 MLP-sized matmul passes (actor on s and s', target twin on s', twin forward + backward
on s, twin forward + input gradient on a~, actor backward); nothing is computed twice. An image adds three passes
of the shared encoder (forward + backward on s, forward on s' with the current and the target params) on the pooled
image; the actor reads the features of s the critic step computed (in its own step too, as DrQ-v2: the heads are
the updated ones, the features those before). The replay buffer stays out of the gradient-step carry and out of the
learning_starts ``cond`` (a select under vmap), so it is never copied.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from temporl_jax.agents import buffer as replay
from temporl_jax.agents import common, networks
from temporl_jax.agents.common import static_field
from temporl_jax.agents.networks import Actor, QNetwork, SACNetworks

_LOG2 = float(np.log(2.0))
_HALF_LOG_2PI = float(0.5 * np.log(2.0 * np.pi))


@struct.dataclass
class Config(common.AgentConfig):
    """SAC configuration. Defaults are Stable-Baselines3 ``SAC`` defaults
    (SB3 name in brackets where it differs):

    Static (shapes / loop lengths, change them and the code recompiles):
      total_timesteps   700_000   env steps per seed, all parallel envs together
      num_envs          6         parallel envs per seed (the published runs'
                                  n_envs; SB3 then does ``gradient_steps``
                                  updates per 6 transitions)
      eval_every        10_002    env steps per ``train_chunk`` (``steps_per_chunk``);
                                  a multiple of num_envs * train_freq (10_000 is
                                  not for 6 envs). ``num_chunks = ceil(total_timesteps /
                                  eval_every)``, so a run never trains less than
                                  asked: 70 chunks = 700,140 steps for 700k
      eval_episodes     25        deterministic evaluation episodes per chunk
      eval_ood          False     also evaluate from Sigma_test = 50 Sigma
      buffer_size       1_000_000 replay capacity [buffer_size]; the buffer
                                  holds min(buffer_size, total_timesteps) rows
      learning_starts   100       env steps of uniform random actions before
                                  training [learning_starts]
      batch_size        256       [batch_size]
      train_freq        1         vector-env steps between updates [train_freq]
      gradient_steps    1         updates per ``train_freq`` vector-env steps
                                  (the update-to-data knob); -1 = as many as
                                  transitions collected, like SB3
      hidden            (256,256) ReLU MLP for actor and each critic [net_arch]
      log_std_min/max   -20, 2    clip of the actor's log-std (SB3 constants)
      autotune_alpha    True      learn alpha [ent_coef='auto']; False keeps
                                  alpha = init_alpha fixed [ent_coef=float]
      encoder           "auto"    "mlp": the MLPs on the observation (flattened when it
                                  is not a vector); "conv": a small strided conv encoder
                                  (``networks.ConvEncoder``) for an image (H, W) such as the
                                  SHG-FROG trace, shared as in SAC-AE / DrQ-v2: the twin
                                  critics' heads read its features and only the critic loss
                                  trains it; the actor reads the same features with their
                                  gradient stopped (in its update: those of the batch before
                                  the critic step, as DrQ-v2); the target critics have a
                                  Polyak copy. "auto": conv for 2-D and 3-D observations,
                                  mlp otherwise (vector runs unchanged)
      conv_channels     (16, 32)  output channels of the conv layers
      conv_kernels      (4, 2, 2) kernel = stride of each conv layer (the first
                                  len(conv_channels) are used): 16 x 16 -> 4 x 4 -> 2 x 2
      image_pool        4         an image is average-pooled image_pool x image_pool
                                  before the replay buffer stores it and the encoder reads
                                  it (64 x 64 -> 16 x 16: the knobs are as well decoded
                                  from the pooled SHG-FROG trace as from 32 x 32, and SAC
                                  learns as fast as on the knobs); stored as float16
      feature_dim       50        the encoder ends in Dense(feature_dim), LayerNorm, tanh
                                  (SAC-AE); 0: the heads read the flat conv features.
                                  The design of issue 13 (~4-5x slower on the FROG
                                  trace): image_pool=1, conv_kernels=(8, 2, 2), feature_dim=0
      asymmetric_critic False     True: both critics (and their targets) also see the
                                  privileged laser parameters xi of the transition's episode
                                  (``temporl_jax.envs.privileged_xi``: B, compressor GDD,
                                  TOD, FOD scaled to [0, 1]), stored in the replay buffer
                                  beside the observation; the actor never sees them, so the
                                  policy still runs on a real laser. Needs an env whose state
                                  carries xi (the laser MDPs)
      reward_scale      1.0       critic targets from reward_scale * r (issue 39: MDP-1's r moves ~1e-3 near L1*)
      bad_start_fraction 0.0      training episodes started from rho_0's bad part (``common.training_env``)

    Traced (pytree leaves; vmap over them trains a grid in one jit):
      learning_rate     3e-4      Adam (betas 0.9/0.999, eps 1e-8) for actor,
                                  critics and alpha [learning_rate]
      gamma             0.99      discount [gamma]; the study uses 0.7
      tau               0.005     Polyak coefficient [tau], every gradient
                                  step [target_update_interval=1]
      init_alpha        1.0       initial temperature [ent_coef='auto' ->
                                  init 1.0]
      target_entropy    None      None = 'auto' = -|A| (-3 for the 3 knobs)
                                  [target_entropy]; NaN in hparams() / a
                                  hparams pytree means 'auto' too
      bootstrap_truncation True   False reproduces the bug of the published
                                  runs (done flags did not tell the time
                                  limit from failure): a truncation is stored
                                  as terminal, so the target does not
                                  bootstrap there. Traced, so both variants
                                  can share one jit (vmap over it).
    """

    total_timesteps: int = static_field(700_000)
    num_envs: int = static_field(6)
    eval_every: int = static_field(10_002)
    eval_episodes: int = static_field(25)
    eval_ood: bool = static_field(False)
    buffer_size: int = static_field(1_000_000)
    learning_starts: int = static_field(100)
    batch_size: int = static_field(256)
    train_freq: int = static_field(1)
    gradient_steps: int = static_field(1)
    hidden: Sequence[int] = static_field((256, 256))
    log_std_min: float = static_field(-20.0)
    log_std_max: float = static_field(2.0)
    autotune_alpha: bool = static_field(True)
    encoder: str = static_field("auto")
    conv_channels: tuple = static_field((16, 32))
    asymmetric_critic: bool = static_field(False)
    conv_kernels: tuple = static_field((4, 2, 2))
    image_pool: int = static_field(4)
    feature_dim: int = static_field(50)
    reward_scale: float = static_field(1.0)
    bad_start_fraction: float = static_field(0.0)

    learning_rate: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    init_alpha: float = 1.0
    target_entropy: float | None = None
    bootstrap_truncation: bool = True

    # ------------------------------------------------------------------
    @property
    def steps_per_iteration(self) -> int:
        """One collection step: ``train_freq`` steps of the ``num_envs`` envs."""
        return self.num_envs * self.train_freq

    @property
    def num_gradient_steps(self) -> int:
        return self.steps_per_iteration if self.gradient_steps == -1 else self.gradient_steps

    @property
    def buffer_capacity(self) -> int:
        return int(min(self.buffer_size, self.total_timesteps))

    def hparams(self) -> dict:
        """The traced hyperparameters (non-static fields) as given, python
        numbers, not float32 arrays as PPO's and TRPO's (``init`` casts them).
        ``target_entropy=None`` ('auto') is given as NaN, so the pytree
        structure is the same whether or not it is set; ``init`` turns NaN
        into -|A|."""
        hp = self.traced_fields()
        if hp["target_entropy"] is None:
            hp["target_entropy"] = float("nan")
        return hp

    def validate(self) -> "Config":
        common.check_fields(
            self,
            ints=("total_timesteps", "num_envs", "eval_every", "eval_episodes",
                  "buffer_size", "batch_size", "train_freq"),
            bools=("eval_ood", "autotune_alpha", "bootstrap_truncation", "asymmetric_critic"),
            positive=("learning_rate", "reward_scale"),
            finite=("log_std_min", "log_std_max"),
            intervals={"gamma": "(0, 1]", "tau": "(0, 1]"},
        )
        common.check_positive("learning_starts", self.learning_starts, allow_zero=True, integer=True)
        g = self.gradient_steps
        if isinstance(g, bool) or not isinstance(g, (int, np.integer)) or not (g >= 1 or g == -1):
            raise ValueError(f"gradient_steps must be an int >= 1 or -1, got {g!r} ({type(g).__name__})")
        common.check_hidden(self.hidden)
        networks.check_encoder(self)
        networks.check_image_fields(self)
        common.check_start_mix(self)
        if not self.log_std_min < self.log_std_max:
            raise ValueError(
                f"log_std_min must be < log_std_max, got {self.log_std_min!r}, {self.log_std_max!r}"
            )
        if common.is_checkable(self, "init_alpha"):  # log(0) with a learned alpha
            common.check_positive("init_alpha", self.init_alpha, allow_zero=not self.autotune_alpha)
        if self.target_entropy is not None and common.is_checkable(self, "target_entropy"):
            common.check_finite("target_entropy", self.target_entropy)
        if self.eval_every % self.steps_per_iteration:
            raise ValueError(
                f"eval_every must be a multiple of num_envs * train_freq = "
                f"{self.steps_per_iteration}, got {self.eval_every!r} "
                f"(e.g. {self.eval_every // self.steps_per_iteration * self.steps_per_iteration})"
            )
        if self.total_timesteps < self.eval_every:
            raise ValueError(
                f"total_timesteps must be >= eval_every = {self.eval_every}, got {self.total_timesteps!r}"
            )
        return self


# ----------------------------------------------------------------------------
# Networks (``networks.Actor``, ``networks.QNetwork``: SB3's, PyTorch init)
# and the one path from an observation to them (``networks.SACNetworks``).


def make_networks(config: Config, shape: tuple, act_dim: int) -> SACNetworks:
    """SAC's networks for observations of ``shape`` (as the env gives them)."""
    shape = tuple(int(d) for d in shape)
    encoder = None
    if networks.resolve_encoder(config.encoder, shape) == "conv":
        channels = tuple(int(c) for c in config.conv_channels)
        kernels = tuple(int(k) for k in config.conv_kernels)[: len(channels)]
        encoder = networks.ConvEncoder(channels, len(shape), kernels=kernels, feature_dim=int(config.feature_dim))
    return SACNetworks(Actor(act_dim, tuple(config.hidden), config.log_std_min, config.log_std_max),
                    QNetwork(tuple(config.hidden)), encoder, shape, int(config.image_pool))


def squashed_gaussian(mu, log_std, key):
    """Sample a = tanh(u), u ~ N(mu, exp(log_std)); return (a, log pi(a))."""
    eps = jax.random.normal(key, mu.shape, mu.dtype)
    u = mu + jnp.exp(log_std) * eps
    log_normal = -0.5 * eps**2 - log_std - _HALF_LOG_2PI
    log_det = 2.0 * (_LOG2 - u - jax.nn.softplus(-2.0 * u))  # log(1 - tanh(u)^2)
    return jnp.tanh(u), jnp.sum(log_normal - log_det, axis=-1)


def q_values(config: Config, critic_params, obs, action, xi=None, *, obs_shape=None):
    """Both critics' Q(obs, action) (leading axis 2) for a Learner's
    ``critic_params`` or ``target_params``, through the path training uses
    (:meth:`networks.SACNetworks.q`); for diagnostics and tests. ``xi``: the privileged
    laser parameters of an asymmetric critic. ``obs_shape`` (default: a
    vector, the trailing axis of ``obs``): the shape of one observation as
    the env gives it, e.g. (64, 64) for an image."""
    shape = tuple(obs.shape[-1:] if obs_shape is None else obs_shape)
    nets = make_networks(config, shape, action.shape[-1])
    return nets.q(critic_params, nets.prepare(obs), action, xi)


class PrivilegedTransition(NamedTuple):
    """A replay row of the asymmetric critic: a ``buffer.Transition`` plus
    ``xi``, the privileged laser parameters of the transition's episode
    (the same for s and s': xi is fixed within an episode, and an auto-reset
    step's s' is the old episode's final observation)."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    xi: jax.Array  # (k,) float32


def privileged_fn(env, example_state=None):
    """``(state, params) -> (k,) float32``: the privileged information of an
    env state for the asymmetric critic: the env's own ``privileged_xi``
    method where it has one, else ``temporl_jax.envs.privileged_xi`` (the
    laser MDPs' xi scaled to [0, 1]) for states that carry ``xi``
    (``example_state``, e.g. abstract, is checked when given)."""
    own = getattr(env, "privileged_xi", None)
    if callable(own):
        return own
    try:
        from temporl_jax.envs import privileged_xi
    except ImportError:
        privileged_xi = None
    if privileged_xi is None or (example_state is not None and getattr(example_state, "xi", None) is None):
        raise ValueError(f"asymmetric_critic=True needs privileged information: {getattr(env, 'name', env)} "
                         "has no privileged_xi(state, params) method and its state carries no xi "
                         "(the laser MDPs' does: temporl_jax.envs.privileged_xi)")
    return privileged_xi


# ----------------------------------------------------------------------------


def _adam(hp):
    # Built from the traced lr each time: vmapping lr needs no recompile.
    return optax.adam(hp["learning_rate"])


def alpha_value(config: Config, log_alpha, hp):
    """The temperature: learned (exp log_alpha) or the fixed init_alpha."""
    return jnp.exp(log_alpha) if config.autotune_alpha else hp["init_alpha"]


def actor_features(nets: SACNetworks, critic_params, x):
    """The actor's input from a prepared observation ``x``: itself, or the
    shared encoder's features with their gradient stopped (only the critic
    loss trains the encoder)."""
    return jax.lax.stop_gradient(nets.features(critic_params, x)) if nets.shared else x


def batch_features(nets: SACNetworks, critic_params, obs):
    """(the features of a batch of prepared observations, the vjp taking a
    gradient of them to the encoder's params; None without an encoder)."""
    if not nets.shared:
        return obs, None
    return jax.vjp(lambda enc: nets.encoder.apply(enc, obs), critic_params["encoder"])


def temperature_step(config: Config, learner, logp_pi, hp):
    """L_alpha = -log_alpha * mean(log pi + H_target) and its Adam step:
    (alpha_loss, log_alpha, alpha_opt); unchanged with a fixed alpha."""
    alpha_loss = -learner.log_alpha * jnp.mean(logp_pi + hp["target_entropy"])
    if not config.autotune_alpha:
        return alpha_loss, learner.log_alpha, learner.alpha_opt
    g_alpha = -jnp.mean(logp_pi + hp["target_entropy"])
    upd, alpha_opt = _adam(hp).update(g_alpha, learner.alpha_opt, learner.log_alpha)
    return alpha_loss, optax.apply_updates(learner.log_alpha, upd), alpha_opt


def make_gradient_step(config: Config, nets: SACNetworks, asym: bool):
    """``gradient_step(learner, key, replay_buffer, hp) -> (learner, diagnostics)``:
    one iteration of SB3's ``SAC.train`` loop (the module docstring), pure.

    The learner part of the state is carried separately from the replay
    buffer: the buffer is only read here, and keeping it out of the carry
    (and out of the learning_starts cond, a select under vmap) stops XLA
    from copying the whole buffer every iteration."""

    def gradient_step(learner: Learner, key, data: replay.ReplayBuffer, hp):
        k_sample, k_pi, k_next = jax.random.split(key, 3)
        b = replay.sample(data, k_sample, config.batch_size)
        obs, next_obs = nets.from_buffer(b.obs), nets.from_buffer(b.next_obs)
        xi = (b.xi,) if asym else ()  # the critics' privileged input (the actor never sees it)
        alpha = alpha_value(config, learner.log_alpha, hp)  # the pre-update value throughout

        # The batch's features are computed once: the critic loss differentiates
        # through them (encoder_vjp) and the actor reads them with their gradient
        # stopped, here and against the updated critics below (as DrQ-v2).
        feats, encoder_vjp = batch_features(nets, learner.critic_params, obs)
        pi_obs = jax.lax.stop_gradient(feats) if nets.shared else feats

        # a~ ~ pi(.|s) with the current actor; vjp keeps the forward pass for
        # the actor gradient at the end.
        def policy(p):
            return squashed_gaussian(*nets.actor.apply(p, pi_obs), k_pi)

        (a_pi, logp_pi), actor_vjp = jax.vjp(policy, learner.actor_params)

        alpha_loss, log_alpha, alpha_opt = temperature_step(config, learner, logp_pi, hp)

        # Critic target: bootstrap from s' = the true next obs unless terminated; a time limit is not terminal.
        a_next, logp_next = squashed_gaussian(
            *nets.actor.apply(learner.actor_params, actor_features(nets, learner.critic_params, next_obs)), k_next)
        q_next = jnp.min(nets.q(learner.target_params, next_obs, a_next, *xi), axis=0)
        r = b.reward if config.reward_scale == 1.0 else b.reward * config.reward_scale
        y = r + hp["gamma"] * (1.0 - b.terminated) * (q_next - alpha * logp_next)
        y = jax.lax.stop_gradient(y)

        def critic_loss_fn(head_params, f):
            q = nets.q_twin(head_params, f, b.action, *xi)
            return 0.5 * jnp.sum(jnp.mean((q - y) ** 2, axis=1)), q

        if nets.shared:  # the heads' gradient, and the features' taken on to the encoder
            (critic_loss, q), (g_heads, g_feats) = jax.value_and_grad(critic_loss_fn, (0, 1), has_aux=True)(
                nets.heads(learner.critic_params), feats)
            g_critic = {"encoder": encoder_vjp(g_feats)[0], "q": g_heads}
        else:
            (critic_loss, q), g_critic = jax.value_and_grad(critic_loss_fn, has_aux=True)(learner.critic_params, obs)
        upd, critic_opt = _adam(hp).update(g_critic, learner.critic_opt, learner.critic_params)
        critic_params = optax.apply_updates(learner.critic_params, upd)

        # Actor against the updated critics (SB3 order), same a~ and log pi:
        # L_pi = mean(alpha log pi - min_i Q_i(s, a~)); chain rule through a~.
        q_heads = nets.heads(critic_params)

        def neg_min_q(a):
            return -jnp.mean(jnp.min(nets.q_twin(q_heads, pi_obs, a, *xi), axis=0))

        neg_q, g_a = jax.value_and_grad(neg_min_q)(a_pi)
        actor_loss = jnp.mean(alpha * logp_pi) + neg_q
        g_logp = jnp.full_like(logp_pi, alpha / config.batch_size)
        (g_actor,) = actor_vjp((g_a, g_logp))
        upd, actor_opt = _adam(hp).update(g_actor, learner.actor_opt, learner.actor_params)
        actor_params = optax.apply_updates(learner.actor_params, upd)

        tau = hp["tau"]
        target_params = jax.tree.map(lambda t, o: t + tau * (o - t), learner.target_params, critic_params)

        learner = Learner(
            actor_params=actor_params, critic_params=critic_params, target_params=target_params,
            log_alpha=log_alpha, actor_opt=actor_opt, critic_opt=critic_opt, alpha_opt=alpha_opt,
        )
        diag = {
            "critic_loss": critic_loss, "actor_loss": actor_loss, "alpha_loss": alpha_loss,
            "alpha": alpha, "q_mean": jnp.mean(q), "entropy": -jnp.mean(logp_pi),
        }
        return learner, diag

    return gradient_step


@struct.dataclass
class Learner:
    """Everything a gradient step changes."""

    actor_params: dict
    critic_params: dict  # twin: every leaf has a leading axis of 2
    target_params: dict
    log_alpha: jax.Array
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    alpha_opt: optax.OptState


@struct.dataclass
class TrainState:
    learner: Learner
    buffer: replay.ReplayBuffer
    env_state: object  # batched over num_envs
    obs: jax.Array  # (num_envs, obs_dim)
    key: jax.Array
    env_steps: jax.Array  # () int32, cumulative per seed
    hparams: dict

    @property
    def actor_params(self):
        return self.learner.actor_params


_DIAGNOSTICS = ("critic_loss", "actor_loss", "alpha_loss", "alpha", "q_mean", "entropy")


def make_train(config: Config, env, env_params, *, eval_env=None) -> common.Trainer:
    """Build the Trainer (see ``temporl_jax.agents``).

    ``eval_env`` (default ``env``) evaluates with another env object on the
    same ``env_params``: e.g. train on ``make("TempoRL-MDP2",
    full_info=False)`` (skips the L1 the reward does not need) and evaluate
    on the full-info env, whose terminal L1 the metrics report.
    """
    config = config.validate()
    eval_env = env if eval_env is None else eval_env
    # any gymnax env with a Box action space: the policy acts in [-1, 1]^n, mapped
    # onto other bounds (Pendulum-v1's [-2, 2]); the laser MDPs' pass as they are
    env, eval_env = common.training_env(config, env, env_params), common.unit_action_env(eval_env, env_params)
    if len(env.action_space(env_params).shape) != 1:
        raise ValueError("SAC expects a flat Box action space")
    _, act_dim = common.env_dims(env, env_params)
    nets = make_networks(config, networks.obs_shape(env, env_params), act_dim)
    actor, qnet, shared = nets.actor, nets.qnet, nets.shared
    asym = bool(config.asymmetric_critic)
    if asym:
        _, probe_state = jax.eval_shape(env.reset_env, jax.random.key(0), env_params)
        xi_fn = privileged_fn(env, probe_state)
        xi_of = jax.vmap(xi_fn, in_axes=(0, None))  # (num_envs,) states -> (num_envs, k)
        xi_shape = jax.eval_shape(xi_fn, probe_state, env_params).shape
        if len(xi_shape) != 1:
            raise ValueError(f"privileged_xi must return a vector, got shape {xi_shape}")
    auto_entropy = -float(act_dim)  # SB3 target_entropy='auto'
    n_envs = config.num_envs
    n_grad = config.num_gradient_steps
    env_reset, vec_step = common.vector_env(env, env_params, n_envs)

    actor_input = partial(actor_features, nets)
    alpha_of = partial(alpha_value, config)

    # -- init ------------------------------------------------------------------
    def init(key, hp) -> TrainState:
        te = hp["target_entropy"]
        hp = {**hp, "target_entropy": jnp.where(jnp.isnan(te), auto_entropy, te),
              "bootstrap_truncation": hp["bootstrap_truncation"].astype(bool)}
        key, k_actor, k_q1, k_q2, k_env = jax.random.split(key, 5)
        dummy_obs = nets.prepare(jnp.zeros(nets.shape, jnp.float32))
        dummy_act = jnp.zeros((act_dim,), jnp.float32)
        dummy_xi = (jnp.zeros(xi_shape, jnp.float32),) if asym else ()
        if shared:
            enc_params = nets.encoder.init(jax.random.fold_in(k_actor, 1), dummy_obs)
            dummy_obs = nets.encoder.apply(enc_params, dummy_obs)  # the heads' and the actor's input
        actor_params = actor.init(k_actor, dummy_obs)
        # Different keys for the two critics: identical twins would make the
        # min in the target a no-op (a bug once shipped by Stoix).
        critic_params = jax.vmap(lambda k: qnet.init(k, dummy_obs, dummy_act, *dummy_xi))(jnp.stack([k_q1, k_q2]))
        if shared:
            critic_params = {"encoder": enc_params, "q": critic_params}
        obs, env_state = env_reset(k_env)
        stored = jnp.zeros(nets.stored_shape, nets.store_dtype)
        example = replay.Transition(
            obs=stored, action=dummy_act, reward=jnp.zeros((), jnp.float32),
            next_obs=stored, terminated=jnp.zeros((), jnp.float32),
        )
        if asym:
            example = PrivilegedTransition(*example, xi=dummy_xi[0])
        if config.autotune_alpha:
            log_alpha = jnp.log(hp["init_alpha"])
        else:  # fixed alpha is read from hparams directly; log_alpha unused
            log_alpha = jnp.zeros((), jnp.float32)
        opt = optax.adam(1.0)  # Adam's state does not depend on the lr
        learner = Learner(
            actor_params=actor_params,
            critic_params=critic_params,
            target_params=critic_params,
            log_alpha=log_alpha,
            actor_opt=opt.init(actor_params),
            critic_opt=opt.init(critic_params),
            alpha_opt=opt.init(log_alpha),
        )
        return TrainState(
            learner=learner,
            buffer=replay.init(config.buffer_capacity, example),
            env_state=env_state,
            obs=obs.astype(jnp.float32),
            key=key,
            env_steps=jnp.zeros((), jnp.int32),
            hparams=hp,
        )

    gradient_step = make_gradient_step(config, nets, asym)

    # -- one vector-env step in all envs -----------------------------------
    def env_step(ts: TrainState, _):
        key, k_pi, k_rand, k_env = jax.random.split(ts.key, 4)
        mu, log_std = actor.apply(ts.learner.actor_params,
                                  actor_input(ts.learner.critic_params, nets.prepare(ts.obs)))
        a_pi, _ = squashed_gaussian(mu, log_std, k_pi)
        a_rand = jax.random.uniform(k_rand, a_pi.shape, jnp.float32, -1.0, 1.0)
        action = jnp.where(ts.env_steps < config.learning_starts, a_rand, a_pi)
        obs, env_state, reward, terminated, truncated, info = vec_step(k_env, ts.env_state, action)
        done = terminated | (truncated & ~ts.hparams["bootstrap_truncation"])
        tr = replay.Transition(
            obs=nets.to_buffer(ts.obs), action=action, reward=reward.astype(jnp.float32),
            next_obs=nets.to_buffer(info["final_observation"]),
            terminated=done.astype(jnp.float32),
        )
        if asym:
            # xi of the state BEFORE the step: the episode this transition belongs
            # to (after an auto-reset env_state is the next episode's)
            tr = PrivilegedTransition(*tr, xi=xi_of(ts.env_state, env_params).astype(jnp.float32))
        ts = ts.replace(
            buffer=replay.add_batch(ts.buffer, tr), env_state=env_state,
            obs=obs.astype(jnp.float32), key=key, env_steps=ts.env_steps + n_envs,
        )
        return ts, jnp.mean(tr.reward)

    def iteration(ts: TrainState, _):
        ts, rewards = jax.lax.scan(env_step, ts, None, length=config.train_freq)
        key, k_upd = jax.random.split(ts.key)
        step = partial(gradient_step, data=ts.buffer, hp=ts.hparams)

        def train(learner):
            return jax.lax.scan(step, learner, jax.random.split(k_upd, n_grad))

        def skip(learner):
            return learner, {k: jnp.zeros((n_grad,), jnp.float32) for k in _DIAGNOSTICS}

        # SB3 trains once num_timesteps > learning_starts (after collecting).
        trained = ts.env_steps > config.learning_starts
        learner, diag = jax.lax.cond(trained, train, skip, ts.learner)
        ts = ts.replace(learner=learner, key=key)
        diag = {k: jnp.mean(v) for k, v in diag.items()}
        return ts, (diag, trained, jnp.mean(rewards))

    # -- the contract ------------------------------------------------------------
    def act(ts: TrainState, obs):
        mu, _ = actor.apply(ts.learner.actor_params, actor_input(ts.learner.critic_params, nets.prepare(obs)))
        return jnp.tanh(mu)

    def summarize(ts: TrainState, out):
        # diagnostics averaged over the iterations that trained (after learning_starts)
        diag, trained, rewards = out
        w = trained.astype(jnp.float32)
        n = jnp.maximum(jnp.sum(w), 1.0)
        metrics = {k: jnp.sum(v * w) / n for k, v in diag.items()}
        metrics["alpha"] = alpha_of(ts.learner.log_alpha, ts.hparams)  # the value at the end of the chunk
        metrics["train_reward"] = jnp.mean(rewards)
        return metrics

    return common.make_trainer(config, env_params, eval_env, init=init, iteration=iteration,
                               summarize=summarize, act=act)
