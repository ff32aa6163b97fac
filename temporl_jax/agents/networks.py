"""The agents' networks and the code that depends on an observation's shape.

A vector observation feeds :class:`MLP` as it is; an image (H, W) or
(H, W, C), such as the 64 x 64 SHG-FROG trace, feeds a :class:`ConvEncoder`
first (``encoder="conv"``, chosen by :func:`resolve_encoder`). Split out of
``agents.common`` so the network code has one owner; ``common`` re-exports
the names other modules import from it.
"""

from __future__ import annotations

from typing import Callable, Sequence

import flax.linen as nn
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


# Kernel = stride of the conv layers, first to last: non-overlapping patches,
# so a 64 x 64 trace becomes 8 x 8 after the first layer and 4 x 4 after the second.
CONV_LAYERS = (8, 2, 2)


class ConvEncoder(nn.Module):
    """A small strided conv net: image (batch..., H, W) or (batch..., H, W, C)
    -> flat features (batch..., F), ReLU after every layer.

    Layer i is a convolution with ``channels[i]`` output channels whose kernel
    equals its stride (``CONV_LAYERS[i]``, 'VALID' on an image zero-padded to
    a multiple of it): it reads non-overlapping k x k patches, so it is
    computed as a reshape and one matmul. Same function as ``nn.Conv``, but
    XLA's CPU convolution turns per-seed (vmapped) kernels into a grouped
    convolution ~16x slower than the batched matmul (measured: 273 vs 17 ms
    for a forward and backward pass of 5 seeds x 128 traces). A 2-D image
    (``image_ndim`` 2) gets a channel axis. With the default (16, 32) a
    64 x 64 SHG-FROG trace gives 4 x 4 x 32 = 512 features for ~0.13 M
    multiply-adds; the MLP that follows (the agent's ``hidden``) reads them.
    """

    channels: Sequence[int] = (16, 32)
    image_ndim: int = 2
    kernel_init: Callable = nn.initializers.orthogonal(np.sqrt(2))

    @nn.compact
    def __call__(self, x):
        if self.image_ndim == 2:
            x = x[..., None]
        for c, k in zip(self.channels, CONV_LAYERS):
            *batch, h, w, ch = x.shape
            ph, pw = -h % k, -w % k
            if ph or pw:
                x = jnp.pad(x, [(0, 0)] * len(batch) + [(0, ph), (0, pw), (0, 0)])
                h, w = h + ph, w + pw
            x = x.reshape(*batch, h // k, k, w // k, k, ch)
            x = jnp.swapaxes(x, -4, -3).reshape(*batch, h // k, w // k, k * k * ch)
            x = nn.relu(nn.Dense(int(c), kernel_init=self.kernel_init)(x))
        return x.reshape(x.shape[:-3] + (-1,))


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
