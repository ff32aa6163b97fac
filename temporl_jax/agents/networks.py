"""The agents' networks and the code that depends on an observation's shape.

A vector observation feeds :class:`MLP` as it is; an image (H, W) or
(H, W, C), such as the 64 x 64 SHG-FROG trace, feeds a :class:`ConvEncoder`
first (``encoder="conv"``, chosen by :func:`resolve_encoder`). Split out of
``agents.common`` so the network code has one owner; ``common`` re-exports
the names other modules import from it.
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np


def _got(value) -> str:
    return f"got {value!r} ({type(value).__name__})"


class MLP(nn.Module):
    """Plain tanh/relu MLP; SB3's default policies are two hidden layers."""

    hidden: Sequence[int] = (64, 64)
    out: int = 1
    activation: str = "tanh"
    out_scale: float = 1.0  # orthogonal init gain of the last layer

    @nn.compact
    def __call__(self, x):
        act = {"tanh": nn.tanh, "relu": nn.relu}[self.activation]
        for h in self.hidden:
            x = act(nn.Dense(h, kernel_init=nn.initializers.orthogonal(np.sqrt(2)))(x))
        return nn.Dense(self.out, kernel_init=nn.initializers.orthogonal(self.out_scale))(x)


# ---------------------------------------------------------------- observations: vectors or images

ENCODERS = ("auto", "mlp", "conv")


def obs_shape(env, env_params) -> tuple:
    """The shape of one observation (a vector (n,), an image (H, W) or (H, W, C))."""
    return tuple(int(d) for d in env.observation_space(env_params).shape)


def resolve_encoder(encoder: str, shape: tuple) -> str:
    """The encoder an agent uses for observations of ``shape``: "mlp" (the
    networks see the observation flattened to a vector: exactly today's
    networks for a vector observation) or "conv" (a :class:`ConvEncoder` in
    front of each network, for an image (H, W) or (H, W, C)). ``"auto"``
    (the agents' default): "conv" for 2-D and 3-D observations, "mlp" for the
    rest."""
    if encoder not in ENCODERS:
        raise ValueError(f"encoder must be one of {ENCODERS}, got {encoder!r}")
    if encoder == "auto":
        return "conv" if len(shape) in (2, 3) else "mlp"
    if encoder == "conv" and len(shape) not in (2, 3):
        raise ValueError(f"encoder='conv' needs an image observation, (H, W) or (H, W, C); got shape {shape}")
    return encoder


def flatten_obs(obs, shape: tuple):
    """``obs`` with leading batch axes and trailing observation axes of
    ``shape`` -> (batch..., prod(shape)); a vector observation as it is."""
    if len(shape) == 1:
        return obs
    return obs.reshape(obs.shape[: obs.ndim - len(shape)] + (int(np.prod(shape)),))


def pooled_statistics(shape: tuple) -> bool:
    """Observation normalisation (``normalize_obs``) of an image keeps ONE
    running mean and variance over all its pixels (the image is shifted and
    scaled as a whole, its structure kept): per-pixel statistics would blow
    up the near-constant dark pixels of a trace (variance ~0) into noise.
    Vector observations keep per-component statistics (VecNormalize)."""
    return len(shape) > 1


def rms_batch(obs, shape: tuple):
    """The samples of a batch of observations (leading axes batch) that feed
    the running statistics: the observations themselves, or every pixel of
    every image when :func:`pooled_statistics`."""
    return obs.reshape(-1) if pooled_statistics(shape) else obs


def check_encoder(config):
    """Validate the ``encoder`` / ``conv_channels`` fields of a Config."""
    if config.encoder not in ENCODERS:
        raise ValueError(f"encoder must be one of {ENCODERS}, got {config.encoder!r}")
    ch = config.conv_channels
    if (not isinstance(ch, (tuple, list)) or not 1 <= len(ch) <= len(CONV_LAYERS)
            or not all(isinstance(c, (int, np.integer)) and not isinstance(c, bool) and c > 0 for c in ch)):
        raise ValueError(f"conv_channels must be 1 to {len(CONV_LAYERS)} positive ints like (16, 32), {_got(ch)}")


def check_image_fields(config):
    """Validate the ``conv_kernels``, ``image_pool`` and ``feature_dim`` fields of a Config (SAC's)."""
    k, n = config.conv_kernels, len(config.conv_channels) if isinstance(config.conv_channels, (tuple, list)) else 0
    if (not isinstance(k, (tuple, list)) or len(k) < max(n, 1)
            or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v > 0 for v in k)):
        raise ValueError(f"conv_kernels must be positive ints, at least one per conv_channels entry "
                         f"({n}), like (4, 2, 2); got {k!r} ({type(k).__name__})")
    for name, low in (("image_pool", 1), ("feature_dim", 0)):
        v = getattr(config, name)
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
            raise ValueError(f"{name} must be an integer >= {low}, {_got(v)}")


# Kernel = stride of the conv layers, first to last: non-overlapping patches,
# so a 64 x 64 trace becomes 8 x 8 after the first layer and 4 x 4 after the second.
CONV_LAYERS = (8, 2, 2)


class ConvEncoder(nn.Module):
    """A small strided conv net: image (batch..., H, W) or (batch..., H, W, C)
    -> flat features (batch..., F), ReLU after every layer.

    Layer i is a convolution with ``channels[i]`` output channels whose kernel
    equals its stride (``kernels[i]``, default ``CONV_LAYERS``; 'VALID' on an
    image zero-padded to a multiple of it): it reads non-overlapping k x k
    patches, so it is computed as a reshape and one matmul. Same function as
    ``nn.Conv``, but XLA's CPU convolution turns per-seed (vmapped) kernels
    into a grouped convolution ~16x slower than the batched matmul (measured:
    273 vs 17 ms for a forward and backward pass of 5 seeds x 128 traces). A
    2-D image (``image_ndim`` 2) gets a channel axis. With the default
    (16, 32) a 64 x 64 SHG-FROG trace gives 4 x 4 x 32 = 512 features for
    ~0.1 M multiply-adds; the MLP that follows (the agent's ``hidden``) reads
    them.

    ``feature_dim`` > 0 ends the encoder as SAC-AE does (Yarats et al. 2019):
    a Dense to ``feature_dim`` features, LayerNorm, tanh. The networks behind
    it then read a short, bounded vector whatever the image size, and the
    projection is computed once for all the heads that share the encoder.
    """

    channels: Sequence[int] = (16, 32)
    image_ndim: int = 2
    kernel_init: Callable = nn.initializers.orthogonal(np.sqrt(2))
    kernels: Sequence[int] = CONV_LAYERS
    feature_dim: int = 0

    @nn.compact
    def __call__(self, x):
        if self.image_ndim == 2:
            x = x[..., None]
        for c, k in zip(self.channels, self.kernels):
            *batch, h, w, ch = x.shape
            x = _pad_to_multiple(x, k)
            h, w = x.shape[-3], x.shape[-2]
            x = x.reshape(*batch, h // k, k, w // k, k, ch)
            x = jnp.swapaxes(x, -4, -3).reshape(*batch, h // k, w // k, k * k * ch)
            x = nn.relu(nn.Dense(int(c), kernel_init=self.kernel_init)(x))
        x = x.reshape(x.shape[:-3] + (-1,))
        if self.feature_dim:
            x = jnp.tanh(nn.LayerNorm()(nn.Dense(int(self.feature_dim), kernel_init=self.kernel_init)(x)))
        return x


def _pad_to_multiple(x, k: int):
    """NHWC ``x`` zero-padded at the bottom / right to H and W multiples of ``k``."""
    ph, pw = -x.shape[-3] % k, -x.shape[-2] % k
    if ph or pw:
        x = jnp.pad(x, [(0, 0)] * (x.ndim - 3) + [(0, ph), (0, pw), (0, 0)])
    return x


def pooled_shape(shape: tuple, factor: int) -> tuple:
    """The shape of an image of ``shape`` ((H, W) or (H, W, C)) after
    :func:`pool_image` by ``factor``."""
    return (-(-shape[0] // factor), -(-shape[1] // factor)) + tuple(shape[2:])


def pool_image(x, factor: int, image_ndim: int):
    """``factor`` x ``factor`` average pooling of images (batch..., H, W) or
    (batch..., H, W, C), zero-padded at the bottom / right to multiples of
    ``factor``; ``factor`` 1 returns ``x``. A fixed linear map: pooling an
    image before the replay buffer stores it equals pooling it when a network
    reads it, at a ``factor`` ** 2 smaller buffer and batch."""
    if factor == 1:
        return x
    y = x[..., None] if image_ndim == 2 else x
    y = _pad_to_multiple(y, factor)
    *batch, h, w, ch = y.shape
    y = jnp.mean(y.reshape(*batch, h // factor, factor, w // factor, factor, ch), axis=(-4, -2))
    return y[..., 0] if image_ndim == 2 else y


class ConvMLP(nn.Module):
    """:class:`ConvEncoder` followed by :class:`MLP`: the on-policy agents'
    networks for image observations."""

    channels: Sequence[int] = (16, 32)
    image_ndim: int = 2
    hidden: Sequence[int] = (64, 64)
    out: int = 1
    activation: str = "tanh"
    out_scale: float = 1.0

    @nn.compact
    def __call__(self, x):
        x = ConvEncoder(tuple(self.channels), self.image_ndim)(x)
        return MLP(tuple(self.hidden), self.out, self.activation, self.out_scale)(x)


def network(encoder: str, shape: tuple, conv_channels, hidden, out: int, activation: str, out_scale: float):
    """(module, input map) of one on-policy network: for "mlp" today's
    :class:`MLP` on the flattened observation, for "conv" a :class:`ConvMLP`
    on the image as it is."""
    if encoder == "conv":
        return ConvMLP(tuple(conv_channels), len(shape), tuple(hidden), out, activation, out_scale), (lambda x: x)
    return MLP(tuple(hidden), out, activation, out_scale), (lambda x: flatten_obs(x, shape))


# ---------------------------------------------------------------- SAC's actor and critic
# SB3's SAC uses PyTorch's default nn.Linear init (no orthogonal init, unlike
# its on-policy agents): weights and biases U(+-1/sqrt(fan_in)).


def torch_dense(features: int, fan_in: int) -> nn.Dense:
    bound = 1.0 / np.sqrt(fan_in)

    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return nn.Dense(features, kernel_init=init, bias_init=init)


class Actor(nn.Module):
    """obs (or an image's encoder features) -> (mu, log_std) of the pre-tanh Gaussian."""

    act_dim: int
    hidden: Sequence[int] = (256, 256)
    log_std_min: float = -20.0
    log_std_max: float = 2.0

    @nn.compact
    def __call__(self, obs):
        x = obs
        for h in self.hidden:
            x = nn.relu(torch_dense(h, x.shape[-1])(x))
        # SB3 has two heads (mu, log_std) on the same latent; one Dense of
        # width 2|A| is the same function with the same init distribution.
        out = torch_dense(2 * self.act_dim, x.shape[-1])(x)
        mu, log_std = jnp.split(out, 2, axis=-1)
        return mu, jnp.clip(log_std, self.log_std_min, self.log_std_max)


class QNetwork(nn.Module):
    """(obs, action) -> Q, or (obs, action, xi) -> Q for the asymmetric
    critic (xi joins the observation); two of them with separate params form
    the twin. For an image, ``obs`` is the shared encoder's features."""

    hidden: Sequence[int] = (256, 256)

    @nn.compact
    def __call__(self, obs, action, xi=None):
        x = obs
        parts = [x, action] if xi is None else [x, xi, action]
        x = jnp.concatenate(parts, axis=-1)
        for h in self.hidden:
            x = nn.relu(torch_dense(h, x.shape[-1])(x))
        return torch_dense(1, x.shape[-1])(x)[..., 0]


class SACNetworks(NamedTuple):
    """SAC's networks for observations of ``shape`` and how an observation
    reaches them. A vector observation: the MLPs read it as it is (another
    shape flattened). An image: :func:`prepare` average-pools it (what the
    replay buffer stores), the shared ``encoder`` (its params are
    ``critic_params["encoder"]``, the twin heads' ``critic_params["q"]``)
    turns it into the features the actor and the heads read."""

    actor: Actor
    qnet: QNetwork
    encoder: ConvEncoder | None  # None: a vector observation
    shape: tuple  # one observation as the env gives it
    pool: int

    @property
    def shared(self) -> bool:
        return self.encoder is not None

    @property
    def stored_shape(self) -> tuple:
        """One observation as the replay buffer keeps it (:meth:`to_buffer`)."""
        return pooled_shape(self.shape, self.pool) if self.shared else self.shape

    @property
    def store_dtype(self):
        return jnp.float16 if self.shared else jnp.float32  # an image at half the memory

    def prepare(self, obs):
        """Observations (batch..., *shape) -> the networks' input, float32:
        a vector as it is (another shape flattened), an image pooled."""
        if not self.shared:
            return flatten_obs(obs, self.shape)
        return pool_image(obs.astype(jnp.float32), self.pool, len(self.shape))

    def to_buffer(self, obs):
        """Observations -> the replay buffer's rows: an image pooled, float16."""
        if not self.shared:
            return obs.astype(jnp.float32)
        return self.prepare(obs).astype(jnp.float16)

    def from_buffer(self, stored):
        """Replay rows -> the networks' input (:meth:`prepare` of the observation)."""
        return stored.astype(jnp.float32) if self.shared else flatten_obs(stored, self.shape)

    def features(self, critic_params, x):
        """What the actor and the critics' heads read: the prepared (vector)
        observation itself, or the shared encoder's features of an image."""
        return self.encoder.apply(critic_params["encoder"], x) if self.shared else x

    def heads(self, critic_params):
        return critic_params["q"] if self.shared else critic_params

    def q_twin(self, head_params, feats, action, xi=None):
        """Both critics' Q (leading axis 2) from ``heads(critic_params)`` and
        features. Each critic gets its own copy of the (small) input: every
        matmul is then a plain batched one (with a shared input XLA transposed
        the (2, B, 256) activations for the weight gradients; seen in profiles)."""
        twice = lambda x: jnp.broadcast_to(x, (2,) + x.shape)
        args = (feats, action) if xi is None else (feats, action, xi)
        return jax.vmap(self.qnet.apply)(head_params, *map(twice, args))

    def q(self, critic_params, x, action, xi=None):
        """Both critics' Q of a prepared observation ``x``."""
        return self.q_twin(self.heads(critic_params), self.features(critic_params, x), action, xi)
