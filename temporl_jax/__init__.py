"""temporl-jax: laser pulse temporal shaping with deep RL, in JAX.

    env, params = temporl_jax.make("TempoRL-MDP2")
    obs, state = env.reset(key, params)
    obs, state, reward, terminated, truncated, info = env.step(key, state, action, params)
"""

from __future__ import annotations

__version__ = "0.1.0"

from ._malloc import tune_malloc as _tune_malloc
from ._xla_cpu import guard_multi_device_fft as _guard_multi_device_fft

_tune_malloc()  # see _malloc.py: removes per-call page faults on XLA CPU
_guard_multi_device_fft()  # see _xla_cpu.py: several forced CPU devices, jaxlib >= 0.11

_REGISTRY = {
    "TempoRL-MDP1": "ShapeMatchingEnv",
    "TempoRL-MDP2": "PhysicsInformedEnv",
    "PointProbe": "PointProbe",
    "TimeLimitProbe": "TimeLimitProbe",
}

ENV_IDS = tuple(_REGISTRY)


def make(env_id: str, *, spectrum=None, spectrum_path=None, gain_path=None, parity: bool = True, full_info: bool = True, **params):
    """Build an environment and its default parameters: ``(env, env_params)``.

    Laser environments take an optional ``spectrum`` (a ``Spectrum``) or
    ``spectrum_path`` + ``gain_path`` (measured files; default: the embedded
    parametric spectrum), ``parity`` (reference conventions, default True),
    ``full_info`` (False computes only what the reward needs) and parameter
    overrides such as ``b_integral=1.0`` or ``reward_coefficients=(1, 1)``
    (see ``envs.make_params``).
    """
    from . import envs

    if env_id not in _REGISTRY:
        raise ValueError(f"unknown environment {env_id!r}; expected one of {ENV_IDS}")
    cls = getattr(envs, _REGISTRY[env_id])
    if env_id.startswith("TempoRL"):
        if spectrum is None and (spectrum_path or gain_path):
            if not (spectrum_path and gain_path):
                raise ValueError("give both spectrum_path and gain_path (measured spectrum and gain files)")
            from .spectra import load_spectrum

            spectrum = load_spectrum(spectrum_path, gain_path, parity=parity)
        elif spectrum is None:
            from .spectra import default_spectrum

            spectrum = default_spectrum(parity=parity)
        env = cls(spectrum, full_info=full_info, **params)
    else:
        env = cls()
        if params:
            raise ValueError(f"{env_id} takes no parameter overrides, got {sorted(params)}")
    return env, env.default_params


def _register_with_gymnax():
    try:
        from gymnax import registration
    except Exception:  # gymnax missing or changed: our own registry still works
        return
    for env_id in ("TempoRL-MDP1", "TempoRL-MDP2"):
        try:
            registration.register(env_id, lambda env_id=env_id, **kw: make(env_id, **kw)[0])
        except (ValueError, AttributeError):
            pass


_register_with_gymnax()
