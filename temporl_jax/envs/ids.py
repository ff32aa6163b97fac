"""The environment ids: the one table of ids, MDPs and observation suffixes (``make`` builds them:
``envs.registry``). No imports: ``temporl_jax`` re-exports these at import without loading jax."""

from __future__ import annotations

__all__ = ["ENV_IDS", "MDP_IDS", "OBSERVATION_SUFFIX", "env_id", "env_spec"]

_REGISTRY = {
    "TempoRL-MDP1": "ShapeMatchingEnv",
    "TempoRL-MDP2": "PhysicsInformedEnv",
    "PointProbe": "PointProbe",
    "TimeLimitProbe": "TimeLimitProbe",
}
MDP_IDS = {1: "TempoRL-MDP1", 2: "TempoRL-MDP2"}
# What the agent observes -> the suffix of the laser env id (issue 13.2): the
# paper's normalised knobs, the knobs plus the last measured (FWHM, peak
# intensity) pairs, or the SHG-FROG trace. The one table of these suffixes.
OBSERVATION_SUFFIX = {"knobs": "", "measured": "-Measured", "frog": "-FROG"}
# Observation variants of the laser MDPs: id -> (base id, constructor kwargs)
_VARIANTS = {
    base + suffix: (base, {"observation": obs})
    for base in MDP_IDS.values()
    for obs, suffix in OBSERVATION_SUFFIX.items()
    if suffix
}
_REGISTRY.update({v: _REGISTRY[base] for v, (base, _) in _VARIANTS.items()})

ENV_IDS = tuple(_REGISTRY)


def env_id(mdp: int, obs: str = "knobs") -> str:
    """The registered id of laser MDP ``mdp`` (1 or 2) observing ``obs``
    (a key of ``OBSERVATION_SUFFIX``): ``env_id(2, "measured")`` is
    ``"TempoRL-MDP2-Measured"``. Inverse: :func:`env_spec`."""
    if isinstance(mdp, bool) or mdp not in MDP_IDS:
        raise ValueError(f"unknown MDP {mdp!r}; expected one of {list(MDP_IDS)}")
    if obs not in OBSERVATION_SUFFIX:
        raise ValueError(f"unknown observation {obs!r}; expected one of {list(OBSERVATION_SUFFIX)}")
    return MDP_IDS[mdp] + OBSERVATION_SUFFIX[obs]


def env_spec(env_id: str) -> tuple[int, str]:
    """``(mdp, obs)`` of a registered laser env id, the inverse of
    :func:`env_id`: ``env_spec("TempoRL-MDP1-FROG") == (1, "frog")``."""
    for mdp, base in MDP_IDS.items():
        for obs, suffix in OBSERVATION_SUFFIX.items():
            if env_id == base + suffix:
                return mdp, obs
    laser = [i for i in ENV_IDS if i.startswith("TempoRL")]
    raise ValueError(f"{env_id!r} is not a laser environment id; expected one of {laser}")
