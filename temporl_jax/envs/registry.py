"""``make``: an environment and its default parameters from a registered id (``envs.ids``), its argument
rules (``check_make_args``), and the registration of the ids with gymnax. The env modules are imported when
an environment is made, not before: ``temporl_jax`` re-exports these at import without loading jax."""

from __future__ import annotations

import sys

from temporl_jax.envs.ids import _REGISTRY, _VARIANTS, ENV_IDS

__all__ = ["make", "check_make_args", "install_gymnax_hook"]


def _is_bool(v) -> bool:
    import numpy as np

    return isinstance(v, (bool, np.bool_))


def _resolve_make_args(env_id, spectrum, spectrum_path, gain_path, parity, full_info, params, load_files):
    """make()'s argument rules, in one place: (env class name, constructor
    keywords, spectrum or None). Loads measured files when ``load_files``;
    never builds the pulse model."""
    import os

    if not isinstance(env_id, str) or env_id not in _REGISTRY:
        raise ValueError(f"unknown environment {env_id!r}; expected one of {ENV_IDS}")
    for name, v in (("parity", parity), ("full_info", full_info)):
        if not _is_bool(v):
            raise ValueError(f"{name} must be true or false (a bool), got {v!r}")
    if env_id in _VARIANTS:
        base, fixed = _VARIANTS[env_id]
        for k, v in fixed.items():
            if k in params and params[k] != v:
                raise ValueError(f"{env_id} has {k}={v!r}; got {k}={params[k]!r} (use {base} with {k}=... instead)")
        params = {**params, **fixed}
    if not env_id.startswith("TempoRL"):
        given = sorted(params) + [k for k, v in (("spectrum", spectrum), ("spectrum_path", spectrum_path),
                                                 ("gain_path", gain_path)) if v is not None]
        if given:
            raise ValueError(f"{env_id} takes no parameter overrides, got {sorted(given)}")
        return _REGISTRY[env_id], {}, None
    from temporl_jax.physics.spectra import Spectrum
    from temporl_jax.envs.laser import MODEL_OPTIONS, OBSERVATION_OPTIONS, check_model_options, check_observation_options
    from temporl_jax.envs.laser_params import LaserEnvParams
    from temporl_jax.envs.params import make_params

    if spectrum is not None:
        if not isinstance(spectrum, Spectrum):
            raise ValueError(f"spectrum must be a temporl_jax.physics.spectra.Spectrum, got {type(spectrum).__name__}")
        if spectrum_path or gain_path:
            raise ValueError("give a spectrum or spectrum_path + gain_path, not both")
    elif spectrum_path or gain_path:
        if not (spectrum_path and gain_path):
            raise ValueError("give both spectrum_path and gain_path (measured spectrum and gain files)")
        for name, v in (("spectrum_path", spectrum_path), ("gain_path", gain_path)):
            if not isinstance(v, (str, os.PathLike)):
                raise ValueError(f"{name} must be a file path, got {v!r}")
        if load_files:
            from temporl_jax.physics.spectra import load_spectrum

            spectrum = load_spectrum(spectrum_path, gain_path, parity=bool(parity))
    options = {k: v for k, v in params.items() if k in OBSERVATION_OPTIONS}
    check_observation_options(**options)
    model_options = {k: v for k, v in params.items() if k in MODEL_OPTIONS}
    check_model_options(**model_options)
    make_params(LaserEnvParams(), **{k: v for k, v in params.items() if k not in options and k not in model_options})
    return _REGISTRY[env_id], params, spectrum


def check_make_args(env_id: str, *, spectrum=None, spectrum_path=None, gain_path=None, parity: bool = True,
                    full_info: bool = True, **params) -> None:
    """Raise ValueError (or ``spectra.SpectrumError``) naming the first bad
    argument of ``make(env_id, ...)``, by make's own rules, without building
    the pulse model: the id, its observation variant, make's keywords,
    measured spectrum files (read, as make reads them), the observation
    options and the parameter overrides (``envs.make_params``). make() runs
    this check before it builds anything."""
    _resolve_make_args(env_id, spectrum, spectrum_path, gain_path, parity, full_info, params, load_files=True)


def make(env_id: str, *, spectrum=None, spectrum_path=None, gain_path=None, parity: bool = True, full_info: bool = True,
         laser=None, **params):
    """Build an environment and its default parameters: ``(env, env_params)``.

    Laser environments take an optional ``spectrum`` (a ``Spectrum``) or
    ``spectrum_path`` + ``gain_path`` (measured files; default: the embedded
    parametric spectrum), ``parity`` (reference conventions, default True),
    ``full_info`` (False computes only what the reward needs) and parameter
    overrides such as ``b_integral=1.0``, ``b_integral_range=(1, 3.5)`` or
    ``reward_coefficients=(1, 1)`` (see ``envs.make_params``), and the
    observation: ``observation="knobs" | "measured" | "frog"``,
    ``history=4`` (measurements kept by "measured"), ``measure_at_reset``
    (see ``envs.laser``), ``fast_trig`` (``physics.build_pulse_model``:
    faster phases, not bit for bit the default's); ``laser`` a laser file
    (LASER.json, ``python -m temporl_jax calibrate``: its spectrum and xi,
    ``laser_file.make_arguments``); the ids ``TempoRL-MDP{1,2}-Measured`` and
    ``-FROG`` fix the observation (``env_id(mdp, obs)`` names them). Bad
    arguments raise before anything is built (``check_make_args``).
    """
    from temporl_jax.envs import laser as laser_envs, probe

    if laser is not None:
        from temporl_jax.laser.laser_file import make_arguments

        spectrum, params = make_arguments(laser, spectrum=spectrum, spectrum_path=spectrum_path, gain_path=gain_path,
                                          parity=parity, params=params)
    cls_name, params, spectrum = _resolve_make_args(env_id, spectrum, spectrum_path, gain_path, parity, full_info,
                                                    params, load_files=True)
    cls = getattr(laser_envs if hasattr(laser_envs, cls_name) else probe, cls_name)
    if not env_id.startswith("TempoRL"):
        env = cls()
        return env, env.default_params
    if spectrum is None:
        from temporl_jax.physics.spectra import default_spectrum

        spectrum = default_spectrum(parity=parity)
    env = cls(spectrum, full_info=full_info, **params)
    return env, env.default_params


def _register_with_gymnax(registration) -> None:
    for env_id in [i for i in ENV_IDS if i.startswith("TempoRL")]:
        try:
            registration.register(env_id, lambda env_id=env_id, **kw: make(env_id, **kw)[0])
        except (ValueError, AttributeError):  # registered already, or gymnax changed
            pass


class _GymnaxRegistrationHook:
    """Registers the TempoRL ids with gymnax once ``gymnax.registration`` is
    imported, by whoever imports it: importing gymnax here would start jax's
    backend, which must wait for ``configure_cpu`` and ``jax.distributed``."""

    def find_spec(self, name, path=None, target=None):
        if name != "gymnax.registration":
            return None
        import importlib.machinery

        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is None or spec.loader is None:
            return None
        loader = spec.loader
        exec_module = loader.exec_module

        def exec_and_register(module):
            exec_module(module)
            _register_with_gymnax(module)

        loader.exec_module = exec_and_register
        return spec


def install_gymnax_hook() -> None:
    """Register the ids with gymnax now if it is loaded, else once it is (``_GymnaxRegistrationHook``)."""
    if "gymnax.registration" in sys.modules:
        _register_with_gymnax(sys.modules["gymnax.registration"])
    elif not any(isinstance(f, _GymnaxRegistrationHook) for f in sys.meta_path):
        sys.meta_path.insert(0, _GymnaxRegistrationHook())
