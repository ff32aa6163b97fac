"""A FROG-trace encoder pretrained on the twin's labelled traces, and the env that observes through it.

An image agent's encoder is its expensive part when reward trains it (one critic gradient a step,
issue 38). The twin makes as many labelled SHG-FROG traces as wanted: the knobs and the laser xi
that made each are known. So the encoder is trained supervised instead, then frozen:

- :func:`sample_traces`: knobs ``s`` (half uniform over the cube, half from rho_0 widened to
  0.15, where training starts) at a laser xi drawn from the env's ranges; the trace of each, half
  of them read through the camera's counting noise (``laser.sensors.frog_noise``, 1e4 counts at
  the peak); pooled as SAC pools it; targets (``TARGETS``): the net GDD in knob units (the knob
  plus the compressor's offset: a trace cannot tell them apart), the TOD and FOD knobs, B scaled
  to [0, 1] over its range and x = PI / PI_TL.
- :func:`pretrain`: SAC's own :class:`networks.ConvEncoder` (same channels, kernels, pool,
  feature_dim) with a linear head, mean squared error, Adam, one ``lax.scan``.
- :class:`EncodedObservation`: an env whose observation is the frozen encoder's features of the
  wrapped env's trace, a vector, so SAC trains on it as on the knobs (``encoder="mlp"``): no
  gradient through an encoder, a replay row of ``feature_dim`` floats instead of a pooled image.
- :func:`save_encoder` / :func:`load_encoder`: the artefact, a folder with ``encoder.npz`` (the
  params, tens of kB) and ``encoder.json`` (version, architecture, training command, held-out
  accuracy); nothing in it is imported or pickled.

Default-off: nothing else in the library uses this module unless asked.

    python -m temporl_jax.agents.encoder --out results/encoders/frog-v1 --samples 20000 --steps 3000
"""

from __future__ import annotations

import io
import json
import os
import sys
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from gymnax.environments import environment, spaces

from temporl_jax.physics import constants as K
from temporl_jax.agents.networks import ConvEncoder, pool_image, pooled_shape
from temporl_jax.laser.sensors import FROG_BACKGROUND_COUNTS, FROG_PEAK_COUNTS, frog_noise

VERSION = 1  # of the artefact's format and of what the targets mean
# What a trace tells: the net GDD (the GDD knob plus the compressor's offset from nominal, in knob units:
# a trace sees their sum, never the two apart), the TOD and FOD knobs, B scaled to [0, 1] over its range, x.
TARGETS = ("gdd_net", "tod", "fod", "b_integral", "x")


class EncoderSpec(NamedTuple):
    """The architecture (SAC's defaults: ``sac.Config`` conv_channels, conv_kernels, image_pool, feature_dim)."""

    channels: tuple = (16, 32)
    kernels: tuple = (4, 2, 2)
    pool: int = 4
    feature_dim: int = 50
    image_shape: tuple = (64, 64)


class TraceEncoder(nn.Module):
    """Pooled trace -> (features, predicted targets): the ConvEncoder SAC uses and a linear head."""

    spec: EncoderSpec
    n_targets: int = len(TARGETS)

    def setup(self):
        s = self.spec
        self.encoder = ConvEncoder(tuple(s.channels), len(s.image_shape), kernels=tuple(s.kernels)[: len(s.channels)],
                                   feature_dim=int(s.feature_dim))
        self.head = nn.Dense(self.n_targets)

    def __call__(self, x):
        f = self.encoder(x)
        return f, self.head(f)

    def features(self, x):
        return self.encoder(x)


# ----------------------------------------------------------------------------- labelled traces


def _varying(params) -> np.ndarray:
    """Indices of xi's coordinates that the env's ranges let vary (B and compressor GDD in the studies)."""
    from temporl_jax.envs.laser_params import xi_bounds

    low, high = xi_bounds(params)
    return np.flatnonzero(np.asarray(high) > np.asarray(low))


def sample_traces(key, env, params, n: int, spec: EncoderSpec = EncoderSpec(), noisy_fraction: float = 0.5,
                  peak_counts=FROG_PEAK_COUNTS, background_counts=FROG_BACKGROUND_COUNTS):
    """(pooled traces (n, H/pool, W/pool) float32, targets (n, len(TARGETS)) float32) from the
    twin behind ``env`` (a "frog" laser env with xi ranges); the first ``noisy_fraction`` of the
    rows are camera readings (counting noise), the rest noiseless."""
    from temporl_jax.envs.laser import LaserEnvState, _laser_at, privileged_xi, sample_xi

    if list(_varying(params)) != [0, 1]:
        raise ValueError(f"sample_traces needs an env whose ranges vary B and compressor GDD (2 coordinates of xi), "
                         f"got coordinates {list(_varying(params))} varying: make it with b_integral_range and "
                         "compressor_gdd_range_ps2")
    n_noisy = int(round(noisy_fraction * n))

    def one(k, noisy):
        k_s, k_mix, k_wide, k_xi, k_noise = jax.random.split(k, 5)
        uniform = jax.random.uniform(k_s, (3,), jnp.float32)
        wide = jnp.clip(0.5 + 0.15 * jax.random.normal(k_wide, (3,), jnp.float32), 0.0, 1.0)
        s = jnp.where(jax.random.bernoulli(k_mix), uniform, wide)
        xi = sample_xi(k_xi, params)
        m, trace = env._evaluate(s, env_laser(xi), params)
        trace = jnp.where(noisy, frog_noise(k_noise, trace, peak_counts, background_counts), trace)
        scaled = privileged_xi(LaserEnvState(state=s, time=jnp.int32(0), xi=xi), params)
        gdd_net = s[0] + (xi[1] - nominal_gdd) / span_gdd
        y = jnp.stack([gdd_net, s[1], s[2], scaled[0], m.x])
        return pool_image(trace, spec.pool, 2), y.astype(jnp.float32)

    env_laser = lambda xi: _laser_at(xi, params)  # noqa: E731
    nominal_gdd = float(K.COMPRESSOR_PS[0])
    span_gdd = params.bounds_high_ps[0] - params.bounds_low_ps[0]
    return jax.jit(jax.vmap(one))(jax.random.split(key, n), jnp.arange(n) < n_noisy)


# ----------------------------------------------------------------------------- supervised pretraining


class PretrainConfig(NamedTuple):
    steps: int = 3000
    batch_size: int = 256
    learning_rate: float = 1e-3


def init_params(key, spec: EncoderSpec):
    return TraceEncoder(spec).init(key, jnp.zeros(pooled_shape(spec.image_shape, spec.pool), jnp.float32))


def predict(params, spec: EncoderSpec, pooled):
    """Predicted targets of pooled traces (batch..., h, w)."""
    return TraceEncoder(spec).apply(params, pooled)[1]


def features(params, spec: EncoderSpec, pooled):
    """The frozen encoder's features of pooled traces (what :class:`EncodedObservation` observes)."""
    return TraceEncoder(spec).apply(params, pooled, method=TraceEncoder.features)


def fit(key, spec: EncoderSpec, traces, targets, cfg: PretrainConfig = PretrainConfig()):
    """(params, per-step training loss): Adam on the mean squared error of the targets over
    ``cfg.steps`` minibatches drawn with replacement. Pure: jit / vmap over keys."""
    k_init, k_batch = jax.random.split(key)
    params = init_params(k_init, spec)
    opt = optax.adam(cfg.learning_rate)

    def loss_fn(p, x, y):
        return jnp.mean((predict(p, spec, x) - y) ** 2)

    def step(carry, k):
        p, o = carry
        idx = jax.random.randint(k, (cfg.batch_size,), 0, traces.shape[0])
        loss, g = jax.value_and_grad(loss_fn)(p, traces[idx], targets[idx])
        upd, o = opt.update(g, o, p)
        return (optax.apply_updates(p, upd), o), loss

    (params, _), losses = jax.lax.scan(step, (params, opt.init(params)), jax.random.split(k_batch, cfg.steps))
    return params, losses


def accuracy(params, spec: EncoderSpec, traces, targets, train_targets) -> dict:
    """Held-out mean squared error per target beside the trivial predictor's (the training
    targets' mean) and R^2 = 1 - mse / trivial."""
    pred = np.asarray(predict(params, spec, traces), np.float64)
    y = np.asarray(targets, np.float64)
    mse = np.mean((pred - y) ** 2, axis=0)
    trivial = np.mean((np.asarray(train_targets, np.float64).mean(axis=0) - y) ** 2, axis=0)
    r2 = 1.0 - mse / np.maximum(trivial, 1e-12)
    return {"mse": dict(zip(TARGETS, mse.tolist())), "trivial_mse": dict(zip(TARGETS, trivial.tolist())),
            "r2": dict(zip(TARGETS, r2.tolist())), "mse_all": float(mse.mean()),
            "trivial_mse_all": float(trivial.mean())}


def pretrain(key, env, params, samples: int, held_out: int, spec: EncoderSpec = EncoderSpec(),
             cfg: PretrainConfig = PretrainConfig()) -> tuple:
    """(encoder params, report): traces drawn, the encoder fitted, its accuracy on held-out
    traces drawn apart (noiseless and camera readings reported separately)."""
    k_train, k_test, k_fit = jax.random.split(key, 3)
    x, y = sample_traces(k_train, env, params, samples, spec)
    xt, yt = sample_traces(k_test, env, params, held_out, spec)
    enc, losses = jax.jit(fit, static_argnums=(1, 4))(k_fit, spec, x, y, cfg)
    half = held_out // 2  # the first half of a draw is noisy
    report = {"samples": samples, "held_out": held_out, "final_train_loss": float(np.mean(np.asarray(losses)[-50:])),
              "held_out_noisy": accuracy(enc, spec, xt[:half], yt[:half], y),
              "held_out_noiseless": accuracy(enc, spec, xt[half:], yt[half:], y)}
    return enc, report


# ----------------------------------------------------------------------------- the artefact


def _flat(tree, prefix=""):
    out = {}
    for k, v in tree.items():
        name = f"{prefix}/{k}" if prefix else str(k)
        out.update(_flat(v, name) if isinstance(v, dict) else {name: np.asarray(v)})
    return out


def _unflat(flat: dict) -> dict:
    tree: dict = {}
    for name, v in flat.items():
        node = tree
        *parents, leaf = name.split("/")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = jnp.asarray(v)
    return tree


def save_encoder(folder: str, params, spec: EncoderSpec, meta: dict):
    """Write the artefact (``encoder.npz`` + ``encoder.json``), each file atomically."""
    from temporl_jax.runtime.files import write_atomic, write_json

    buf = io.BytesIO()
    np.savez(buf, **_flat(jax.device_get(params)))
    write_atomic(os.path.join(folder, "encoder.npz"), buf.getvalue())
    write_json(os.path.join(folder, "encoder.json"),
               {"version": VERSION, "targets": list(TARGETS), "spec": {k: list(v) if isinstance(v, tuple) else v
                                                                        for k, v in spec._asdict().items()}, **meta})


def load_encoder(folder: str) -> tuple:
    """(params, spec, meta) of an artefact folder; a clear error for a missing or foreign one."""
    meta_path, npz_path = os.path.join(folder, "encoder.json"), os.path.join(folder, "encoder.npz")
    if not (os.path.isfile(meta_path) and os.path.isfile(npz_path)):
        raise ValueError(f"{folder!r} is not an encoder folder: expected encoder.json and encoder.npz in it")
    with open(meta_path) as f:
        meta = json.load(f)
    if meta.get("version") != VERSION or meta.get("targets") != list(TARGETS):
        raise ValueError(f"{folder!r}: encoder version {meta.get('version')!r} with targets {meta.get('targets')!r}, "
                         f"expected version {VERSION} with targets {list(TARGETS)}")
    s = meta["spec"]
    spec = EncoderSpec(tuple(s["channels"]), tuple(s["kernels"]), int(s["pool"]), int(s["feature_dim"]),
                       tuple(s["image_shape"]))
    with np.load(npz_path, allow_pickle=False) as z:
        params = _unflat({k: z[k] for k in z.files})
    return params, spec, meta


# ----------------------------------------------------------------------------- the env seen through the encoder


class EncodedObservation(environment.Environment):
    """``env`` (a "frog" env) observed through a frozen encoder: every observation, also
    ``info["final_observation"]``, is ``features(params, spec, pool(trace))``, (feature_dim,)
    in [-1, 1] (``observe="prediction"``: the predicted targets instead). Dynamics, rewards,
    states (xi for an asymmetric critic) and ``lean()`` are the wrapped env's."""

    def __init__(self, env, params, spec: EncoderSpec, observe: str = "features"):
        super().__init__()
        if observe not in ("features", "prediction"):
            raise ValueError(f"observe must be 'features' or 'prediction', got {observe!r}")
        self._env, self._params, self._spec, self._observe = env, params, spec, observe

    def __getattr__(self, name):  # everything not defined here is the wrapped env's
        if name == "_env":
            raise AttributeError(name)
        return getattr(self._env, name)

    def encode(self, trace):
        pooled = pool_image(jnp.asarray(trace, jnp.float32), self._spec.pool, 2)
        fn = features if self._observe == "features" else predict
        return fn(self._params, self._spec, pooled)

    def lean(self):
        inner = self._env.lean() if hasattr(self._env, "lean") else self._env
        return EncodedObservation(inner, self._params, self._spec, self._observe)

    @property
    def default_params(self):
        return self._env.default_params

    def reset(self, key, params=None):
        obs, state = self._env.reset(key, params)
        return self.encode(obs), state

    def reset_env(self, key, params):
        obs, state = self._env.reset_env(key, params)
        return self.encode(obs), state

    def step(self, key, state, action, params=None):
        obs, state, reward, terminated, truncated, info = self._env.step(key, state, action, params)
        info = {**info, "final_observation": self.encode(info["final_observation"])}
        return self.encode(obs), state, reward, terminated, truncated, info

    def step_env(self, key, state, action, params):
        obs, state, reward, done, info = self._env.step_env(key, state, action, params)
        return self.encode(obs), state, reward, done, info

    def get_obs(self, state, params=None, key=None):
        return self.encode(self._env.get_obs(state, params))

    def is_terminated(self, state, params):
        return self._env.is_terminated(state, params)

    def is_truncated(self, state, params):
        return self._env.is_truncated(state, params)

    def action_space(self, params=None):
        return self._env.action_space(params)

    def observation_space(self, params=None):
        n = self._spec.feature_dim if self._observe == "features" else len(TARGETS)
        low = -1.0 if self._observe == "features" else -jnp.inf
        return spaces.Box(low, -low, (n,), jnp.float32)

    def state_space(self, params=None):
        return self._env.state_space(params)

    @property
    def name(self) -> str:
        return self._env.name + "-Encoded"


# ----------------------------------------------------------------------------- the command


def training_env():
    """The drift study's FROG training env (presets.drift_variants' adaptive-frog): the randomised
    laser, no termination, a reading at reset."""
    from temporl_jax.envs.registry import make
    from temporl_jax.physics.ranges import TRAINING_RANGES

    return make("TempoRL-MDP2-FROG", **dict(TRAINING_RANGES), fwhm_max_ps=1.0e4, measure_at_reset=True)


def main(argv=None) -> int:
    from temporl_jax.runtime.arguments import ArgumentParser, positive_int, prog
    from temporl_jax.runtime.cpu import configure_cpu

    ap = ArgumentParser(prog=prog("python -m temporl_jax.agents.encoder"),
                        description="Pretrain SAC's FROG-trace encoder on the twin's labelled traces (knobs, xi, x "
                                    "from a trace; half of them camera readings) and write the artefact.")
    ap.add_argument("--out", required=True, help="artefact folder (encoder.npz, encoder.json)")
    ap.add_argument("--samples", type=positive_int, default=20_000, help="training traces (default 20000)")
    ap.add_argument("--held-out", type=positive_int, default=2_000, help="held-out traces (default 2000)")
    ap.add_argument("--steps", type=positive_int, default=3_000, help="Adam steps of batch 256 (default 3000)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    configure_cpu()
    env, params = training_env()
    import time

    t0, c0 = time.perf_counter(), time.process_time()
    enc, report = pretrain(jax.random.key(args.seed), env, params, args.samples, args.held_out,
                           cfg=PretrainConfig(steps=args.steps))
    report.update(wall_s=time.perf_counter() - t0, cpu_s=time.process_time() - c0, seed=args.seed,
                  command="python -m temporl_jax.agents.encoder " + " ".join(sys.argv[1:] if argv is None else argv))
    save_encoder(args.out, enc, EncoderSpec(), report)
    print(json.dumps({k: report[k] for k in ("wall_s", "final_train_loss")} |
                     {"held_out_noisy_r2": report["held_out_noisy"]["r2"]}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
