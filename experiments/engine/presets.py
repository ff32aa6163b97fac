"""The sweep's presets and how a preset plus overrides becomes a ``Spec``.

A preset is a full description of a study (grid, budget, agent settings,
environment); command-line overrides replace single fields. ``resolve``
checks the result before anything is trained or written: every agent
``Config`` is built and ``Config.validate``d, every environment setting goes
through ``temporl_jax.envs.make_params``. Why the agent settings are what
they are, and what else was tried, is the study log in results/README.md.
"""

from __future__ import annotations

import dataclasses
import itertools
import json

from temporl_jax.agents import ALGORITHMS as ALGOS  # the one table of algorithms
# The registry's tables: what the agent observes -> the env id's suffix, MDP -> id.
from temporl_jax import MDP_IDS, OBSERVATION_SUFFIX as OBS_SUFFIX
from temporl_jax import env_id as env_id_of
from temporl_jax.physics.ranges import TRAINING_B_RANGE_RAD, TRAINING_COMPRESSOR_GDD_RANGE_PS2, TRAINING_RANGES

# Per-algorithm Config overrides of the paper presets (the Config defaults
# are SB3's; --set restores any of them).
PAPER_AGENTS: dict[str, dict] = {
    # One gradient step per environment step on small nets: the paper's SAC
    # x_T in a fraction of the 700k steps.
    "sac": {"hidden": (64, 64), "gradient_steps": 6, "batch_size": 128},
    # More, shorter KL-bounded updates; observation normalisation lets the
    # policy learn the first-step rescue of the starts already past 20 ps
    # (python -m experiments.studies.bad_starts); lr 1e-3 is sb3-contrib's critic default.
    "trpo": {"n_steps": 512, "learning_rate": 1e-3, "normalize_obs": True, "hidden": (256, 256)},
    # SB3's linear lr schedule freezes the final policy; observation and
    # reward normalisation (the rescue; the -20 penalty against per-step
    # rewards of -2..7).
    "ppo": {"anneal_lr": True, "learning_rate": 1e-3, "normalize_obs": True,
            "normalize_reward": True, "hidden": (256, 256)},
}

# The drifting laser of issue #13: B-integral and compressor GDD uniform in the
# training ranges (temporl_jax.physics.ranges), drawn per episode (envs.make_params).
RANDOMISED_LASER = dict(TRAINING_RANGES)
# how the presets' docs name it: "B in [1, 3.5] rad and compressor GDD in [-287, -247] ps^2"
_TRAINING_TEXT = (f"B in [{TRAINING_B_RANGE_RAD[0]:g}, {TRAINING_B_RANGE_RAD[1]:g}] rad and compressor GDD in "
                  f"[{TRAINING_COMPRESSOR_GDD_RANGE_PS2[0]:g}, {TRAINING_COMPRESSOR_GDD_RANGE_PS2[1]:g}] ps^2")


def robust_variants(frog_steps: int, frog_buffer: int) -> tuple:
    """The training variants of the robust-control study: {nominal, randomised
    laser} x {knobs, measured} observations, the asymmetric critic (it also
    sees xi) on randomised / measured, and the SHG-FROG trace (a conv encoder)
    at ``frog_steps`` steps with a replay buffer of ``frog_buffer`` rows; and the
    measured observation on the randomised laser at gamma 0.9 (a variant may set
    its own gammas; chosen on development seeds, results/robust/screening.md).
    A FROG replay buffer row holds two 64 x 64 float16 traces (obs and next
    obs), so ``frog_buffer`` rows cost 16 kB each per seed."""
    asym = {"sac": {"asymmetric_critic": True}}
    frog = {"sac": {"buffer_size": frog_buffer}}
    return (
        {"name": "nominal-knobs", "obs": "knobs", "env": {}},
        {"name": "randomised-knobs", "obs": "knobs", "env": RANDOMISED_LASER},
        {"name": "nominal-measured", "obs": "measured", "env": {}},
        {"name": "randomised-measured", "obs": "measured", "env": RANDOMISED_LASER},
        {"name": "randomised-measured-asym", "obs": "measured", "env": RANDOMISED_LASER, "agent": asym},
        {"name": "randomised-measured-gamma0.9", "obs": "measured", "env": RANDOMISED_LASER, "gammas": (0.9,)},
        {"name": "nominal-frog", "obs": "frog", "env": {}, "agent": frog, "steps": frog_steps},
        {"name": "randomised-frog", "obs": "frog", "env": RANDOMISED_LASER, "agent": frog, "steps": frog_steps},
    )


# ``doc`` and ``out`` (the default results folder) are not part of the Spec.
PRESETS: dict[str, dict] = {
    "quick": dict(
        doc="SAC and PPO on MDP-2, gamma 0.7, 2 seeds, 30k steps each (small nets, SAC at one "
        "update per step, PPO rollouts of 6 x 256): a few minutes on a 2-core CPU, x_T rises "
        "from ~0.1 to ~0.5-0.75; default --out runs/quick (ignored by git)",
        out="runs/quick",
        algos=("sac", "ppo"),
        mdps=(2,),
        coefs=((1.0, 1.0),),
        gammas=(0.7,),
        seeds=(0, 1),
        steps=30_000,
        eval_every=3_000,
        eval_episodes=10,
        num_envs=None,
        agent={
            # SAC as in the paper presets: x_T ~0.7 after 30k steps instead of ~0.1.
            "sac": {"hidden": (64, 64), "gradient_steps": 6, "batch_size": 128},
            # Rollouts of 6 x 256 = 1536 steps give PPO ~20 updates in 30k steps.
            "ppo": {"n_steps": 256, "batch_size": 64},
        },
        env={},
    ),
    "paper-mdp2": dict(
        doc="the paper's MDP-2 study: PPO, TRPO, SAC x gamma {0.7, 0.8, 0.9} x 5 seeds "
        "x 700k steps, c = (1, 1); the paper's protocol with our agent settings (SAC one "
        "update per env step on (64, 64) nets; PPO and TRPO with observation normalisation, "
        "lr 1e-3 and (256, 256) nets, PPO also reward normalisation and a linear lr "
        "schedule, TRPO 6 x 512 rollouts; --set restores any SB3 default)",
        algos=("ppo", "trpo", "sac"),
        mdps=(2,),
        coefs=((1.0, 1.0),),
        gammas=(0.7, 0.8, 0.9),
        seeds=(0, 1, 2, 3, 4),
        steps=700_000,
        eval_every=None,  # the agents' defaults: ~10k steps, as the paper
        eval_episodes=25,
        num_envs=None,
        agent=PAPER_AGENTS,
        env={},
    ),
}
# The published MDP-1 runs used c = (1, 1) whatever the paper's table headers
# say (PHYSICS.md section 10): that is the grid to compare with its Table 3.
# The coefficients as the paper's Table 3 writes them, (0.1, 1) and (0, 1),
# ride along for SAC at gamma 0.7: the best agent of the MDP-2 study.
PRESETS["paper-mdp1"] = dict(
    PRESETS["paper-mdp2"],
    doc="the paper's MDP-1 study: PPO, TRPO, SAC x gamma {0.7, 0.8, 0.9} x 5 seeds "
    "x 700k steps, c = (1, 1) (what the published runs used), agent settings as paper-mdp2; "
    "plus SAC at gamma 0.7 with the coefficients as the paper writes them, (0.1, 1) and (0, 1)",
    mdps=(1,),
    extra=({"algos": ("sac",), "coefs": ((0.1, 1.0), (0.0, 1.0)), "gammas": (0.7,)},),
)

# Robust control (issue #13): SAC with the paper settings on MDP-2, trained at
# the nominal laser or on the randomised one, for each observation variant;
# experiments/robust.py evaluates the checkpoints over the laser grid.
PRESETS["robust"] = dict(
    PRESETS["paper-mdp2"],
    doc="robust control (#13): SAC (paper settings, gamma 0.7, c = (1, 1)), 5 seeds x 700k steps, "
    f"trained at the nominal laser or with {_TRAINING_TEXT} "
    "drawn per episode, observing the knobs or knobs + measured FWHM / peak intensity (also with "
    "an asymmetric critic that sees xi), and the SHG-FROG trace (conv encoder) at 200k steps; "
    "then python -m experiments.robust --policies DIR",
    out="runs/robust",
    algos=("sac",),
    gammas=(0.7,),
    variants=robust_variants(frog_steps=200_000, frog_buffer=30_000),
)
# a preset's tiny-budget twin for tests and notebooks: 2 seeds x 3k steps (FROG 1.2k), 6 evaluation episodes
QUICK = dict(seeds=(0, 1), steps=3_000, eval_every=600, eval_episodes=6)
PRESETS["robust-quick"] = dict(
    PRESETS["robust"],
    doc="the robust preset at a tiny budget for tests and notebook 06: 2 seeds x 3k steps "
    "(FROG 1.2k), 6 evaluation episodes; default --out runs/robust-quick",
    out="runs/robust-quick",
    **QUICK,
    variants=robust_variants(frog_steps=1_200, frog_buffer=1_200),
)

# Drift control (issue #26): policies that must find the laser they are on from
# their readings. The randomised laser of the robust study, never a termination
# (on a laser a long pulse is a weak pulse: fwhm_max_ps far beyond any window),
# a first observation that holds the start's reading (measure_at_reset), the
# asymmetric critic, gamma 0.9 (the robust study's best, results/robust) and
# eight readings of history for "measured" (four leave two knobs of xi to guess).
# Chosen from the robust study's results, not screened again on development seeds.
NO_TERMINATION = {"fwhm_max_ps": 1.0e4}


def drift_variants(frog_steps: int, frog_buffer: int) -> tuple:
    env = dict(RANDOMISED_LASER, **NO_TERMINATION, measure_at_reset=True)
    asym = {"asymmetric_critic": True}
    return (
        {"name": "adaptive-measured", "obs": "measured", "env": dict(env, history=8), "agent": {"sac": asym}},
        {"name": "adaptive-frog", "obs": "frog", "env": env, "steps": frog_steps,
         "agent": {"sac": dict(asym, buffer_size=frog_buffer)}},
    )


PRESETS["drift"] = dict(
    PRESETS["robust"],
    doc="drift control (#26): SAC (paper settings, gamma 0.9), 5 seeds x 700k steps (FROG 200k), the "
    f"randomised laser ({_TRAINING_TEXT} per episode), no "
    "termination, a first reading at reset, an asymmetric critic; observing knobs + 8 readings of "
    "(FWHM, x) or the SHG-FROG trace; then python -m experiments.drift --policies DIR",
    out="runs/drift-rl",
    gammas=(0.9,),
    variants=drift_variants(frog_steps=200_000, frog_buffer=30_000),
)
PRESETS["drift-quick"] = dict(
    PRESETS["drift"],
    doc="the drift preset at a tiny budget for tests: 2 seeds x 3k steps (FROG 1.2k); default --out runs/drift-quick",
    out="runs/drift-quick",
    **QUICK,
    variants=drift_variants(frog_steps=1_200, frog_buffer=1_200),
)

# Spec fields that set a Config field of every algorithm: (Config field, command-line flag).
CONFIG_FIELDS = {"steps": ("total_timesteps", "--steps"), "eval_every": ("eval_every", "--eval-every"),
                 "eval_episodes": ("eval_episodes", "--eval-episodes"), "num_envs": ("num_envs", "--num-envs")}


@dataclasses.dataclass(frozen=True)
class Spec:
    """A resolved sweep: everything that determines its results."""

    preset: str
    algos: tuple
    mdps: tuple
    coefs: tuple  # ((c1, c2), ...)
    gammas: tuple
    seeds: tuple
    steps: int | None  # env steps per seed; None: the agents' defaults
    eval_every: int | None
    eval_episodes: int | None
    num_envs: int | None
    agent: dict  # algo -> {Config field: value}
    env: dict  # extra keywords of temporl_jax.make (b_integral, ...)
    # None, or a variant axis (issue #13): one group per (algorithm, variant),
    # each variant {"name", "obs" (OBS_SUFFIX key), "env" (make keywords over
    # ``env``), "agent" ({algo: Config fields} over ``agent``), "steps" (its
    # budget; --steps overrides it)}
    variants: tuple | None = None
    # One group (jitted program) per gamma instead of one for all gammas: the
    # same runs in groups that each finish sooner, so that a CPU working through
    # the paper grid in sessions of a few hours lands whole groups.
    group_by_gamma: bool = False
    # None, or further blocks of groups beside the grid, each an algos x coefs x
    # gammas product of its own with every other field shared (the paper's MDP-1
    # table also has the coefficients as written, for one agent and gamma).
    # Command-line grid overrides change the main grid only.
    extra: tuple | None = None

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        if d["variants"] is None:  # the specs of presets without variants, as before they existed
            del d["variants"]
        for key in ("group_by_gamma", "extra"):  # nor these, unset
            if not d[key]:
                del d[key]
        return json.loads(json.dumps(d, default=list))


def default_out(preset: str) -> str:
    """The results folder of a preset when no --out is given."""
    return PRESETS[preset].get("out") or f"results/{preset}"


def config_fields(algo: str) -> dict:
    """The algorithm's Config fields: {name: dataclasses.Field}."""
    from temporl_jax.agents import get_algorithm

    return {f.name: f for f in dataclasses.fields(get_algorithm(algo).Config) if f.init}


def _merge(base: dict, overrides: dict) -> dict:
    names = {f.name for f in dataclasses.fields(Spec)} - {"preset"}
    for key, value in overrides.items():
        if key not in names:
            raise ValueError(f"unknown sweep field {key!r}; expected one of {sorted(names)}")
        if value is None:
            continue
        if key == "agent":
            merged = {a: dict(f) for a, f in base["agent"].items()}
            for algo, fields in value.items():
                merged.setdefault(algo, {}).update(fields)
            base["agent"] = merged
        elif key == "env":
            base["env"] = dict(base["env"], **value)
        else:
            base[key] = value
    return base


def _axis(name: str, values) -> tuple:
    """One axis of the grid: non-empty, no value twice (runs would share files)."""
    values = tuple(values)
    if not values:
        raise ValueError(f"{name} must not be empty")
    if len(set(values)) != len(values):
        raise ValueError(f"{name} has duplicates: {list(values)}")
    return values


VARIANT_KEYS = {"name", "obs", "env", "agent", "steps", "gammas"}


def _variants(variants, chosen, steps_given: bool, gammas_given: bool = False):
    """The preset's variants (normalised), only the ``chosen`` names if given;
    a --steps (--gammas) given on the command line replaces every variant's own
    budget (discount factors)."""
    if variants is None:
        if chosen:
            raise ValueError("this preset has no variants (--variants)")
        return None
    out = []
    for v in variants:
        unknown = set(v) - VARIANT_KEYS
        if unknown or "name" not in v:
            raise ValueError(f"a variant has keys {sorted(VARIANT_KEYS)} ('name' required), got {sorted(v)}")
        if v.get("obs", "knobs") not in OBS_SUFFIX:
            raise ValueError(f"variant {v['name']}: unknown observation {v['obs']!r}; expected one of "
                             f"{list(OBS_SUFFIX)}")
        out.append({"name": str(v["name"]), "obs": v.get("obs", "knobs"), "env": dict(v.get("env") or {}),
                    "agent": {a: dict(f) for a, f in (v.get("agent") or {}).items()},
                    "steps": None if steps_given else v.get("steps")})
        if v.get("gammas") is not None and not gammas_given:  # only where set: older sweep folders lack it
            try:
                if isinstance(v["gammas"], str):
                    raise TypeError
                gammas = tuple(float(g) for g in v["gammas"])
            except (TypeError, ValueError):
                raise ValueError(f"variant {v['name']}: gammas must be a list of numbers, got {v['gammas']!r}") from None
            out[-1]["gammas"] = _axis(f"variant {v['name']}: gammas", gammas)
    names = [v["name"] for v in out]
    _axis("variants", names)
    if chosen:
        missing = [c for c in chosen if c not in names]
        if missing:
            raise ValueError(f"unknown variants {missing}; this preset has {names} (--variants)")
        out = [v for v in out if v["name"] in chosen]
    return tuple(out)


def resolve(preset: str, *, variants=None, **overrides) -> Spec:
    """The preset's spec with ``overrides`` (Spec field -> value; None = keep).

    ``agent`` overrides are merged per algorithm and field into the preset's,
    ``env`` ones into its env. ``seeds`` may be a count. ``variants``: names
    of the preset's variants to keep (None: all). Raises ValueError naming
    any bad value and what was expected."""
    from temporl_jax.agents import get_algorithm
    from temporl_jax.envs import LaserEnvParams, make_params

    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; expected one of {list(PRESETS)}")
    own = {k: v for k, v in PRESETS[preset].items() if k not in ("doc", "out", "variants", "extra")}
    base = _merge(own, overrides)
    chosen_variants = _variants(PRESETS[preset].get("variants"), variants, overrides.get("steps") is not None,
                                overrides.get("gammas") is not None)
    for algo, fields in base["agent"].items():
        known = config_fields(algo)  # unknown algorithms raise, naming the known ones
        for name in fields:
            if name not in known:
                raise ValueError(f"{algo} Config has no field {name!r}; its fields are: {', '.join(sorted(known))}")
            if name == "gamma":
                raise ValueError(f"{algo}.gamma is swept: use --gammas, not --set {algo}.gamma")
    for algo in base["algos"]:
        get_algorithm(algo)
    for m in base["mdps"]:
        if m not in MDP_IDS:
            raise ValueError(f"unknown MDP {m!r}; expected one of {list(MDP_IDS)}")
    coefs = []
    for c in base["coefs"]:
        p = make_params(LaserEnvParams(), reward_coefficients=c)
        coefs.append((float(p.c1), float(p.c2)))
    seeds = base["seeds"]
    seeds = tuple(range(seeds)) if isinstance(seeds, int) and not isinstance(seeds, bool) else seeds
    spec = Spec(
        preset=preset,
        algos=_axis("algos", base["algos"]),
        mdps=_axis("mdps", base["mdps"]),
        coefs=_axis("coefs", coefs),
        gammas=_axis("gammas", base["gammas"]),
        seeds=_axis("seeds", seeds),
        steps=base["steps"],
        eval_every=base["eval_every"],
        eval_episodes=base["eval_episodes"],
        num_envs=base["num_envs"],
        agent={a: dict(f) for a, f in base["agent"].items()},
        env=dict(base["env"]),
        variants=chosen_variants,
        group_by_gamma=base.get("group_by_gamma", False),
    )
    if not isinstance(spec.group_by_gamma, bool):
        raise ValueError(f"group_by_gamma must be True or False, got {spec.group_by_gamma!r}")
    spec = dataclasses.replace(spec, extra=_extra_blocks(PRESETS[preset].get("extra"), spec))
    check_env(spec)
    for variant in spec.variants or ():
        for algo in variant["agent"]:
            known = config_fields(algo)
            for name in variant["agent"][algo]:
                if name not in known or name == "gamma":
                    raise ValueError(f"variant {variant['name']}: {algo} Config field {name!r} cannot be set")
        check_env(spec, variant)
    spec = dataclasses.replace(spec, gammas=tuple(float(g) for g in spec.gammas))
    for block in blocks(spec):  # every Config is built and validated now, not hours in
        for algo, variant in itertools.product(block.algos, spec.variants or (None,)):
            cfg, _ = agent_config(block, algo, variant)
            for gamma in (variant or {}).get("gammas") or block.gammas:
                try:
                    cfg.replace(gamma=gamma).validate()
                except (TypeError, ValueError) as e:
                    raise ValueError(f"{algo}: {e} (--gammas)") from None
    return spec


EXTRA_KEYS = ("algos", "coefs", "gammas")


def _extra_blocks(blocks, spec: Spec) -> tuple | None:
    """The preset's extra blocks, normalised; each must add coefficient pairs of
    its own (so that no run or group name is in two blocks)."""
    from temporl_jax.agents import get_algorithm
    from temporl_jax.envs import LaserEnvParams, make_params

    if not blocks:
        return None
    out, seen = [], set(spec.coefs)
    for i, b in enumerate(blocks):
        if set(b) != set(EXTRA_KEYS):
            raise ValueError(f"extra block {i} needs exactly the keys {list(EXTRA_KEYS)}, got {sorted(b)}")
        coefs = []
        for c in b["coefs"]:
            p = make_params(LaserEnvParams(), reward_coefficients=c)
            coefs.append((float(p.c1), float(p.c2)))
        if seen & set(coefs):
            raise ValueError(f"extra block {i}: coefficients {sorted(seen & set(coefs))} are already in the grid; "
                             "an extra block adds coefficient pairs of its own")
        seen |= set(coefs)
        for algo in b["algos"]:
            get_algorithm(algo)
        out.append({"algos": _axis("algos", b["algos"]), "coefs": _axis("coefs", coefs),
                    "gammas": _axis("gammas", tuple(float(g) for g in b["gammas"]))})
    return tuple(out)


def blocks(spec: Spec) -> list[Spec]:
    """The grid and its extra blocks, each as a Spec of its own."""
    return [dataclasses.replace(spec, extra=None)] + [dataclasses.replace(spec, extra=None, **b)
                                                      for b in spec.extra or ()]


def _count(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool) and x > 0


def _fit_eval_every(total: int, per_iteration: int) -> int:
    """The evaluation interval for a run of ``total`` steps below its
    interval: whole iterations (SAC's Config requires that), at most
    ``total`` (every Config requires that): the whole iterations covering
    ``total`` split into the fewest equal chunks that fit, since each chunk
    ends in an evaluation (2000 steps of 6: 2 x 1002 = 2004 trained, one
    chunk of 2004 would exceed the 2000; 1000 steps: 2 x 504 = 1008, where
    167 chunks of 6 would train 1002). ``total`` itself where no whole
    iteration fits."""
    if not _count(per_iteration):
        return total
    iterations = -(-total // per_iteration)
    for chunks in range(1, iterations + 1):
        size = -(-iterations // chunks) * per_iteration
        if size <= total:
            return size
    return total


def agent_config(spec: Spec, algo: str, variant: dict | None = None):
    """(Config, notes) of ``algo`` in ``spec``: the Config defaults, the
    spec's budget fields, then the per-algorithm overrides (and those of
    ``variant``, one of ``spec.variants``, with its budget); validated.
    SAC's chunk is a whole number of vector steps (num_envs * train_freq):
    an eval_every from the spec that is not is rounded down, with a note; an
    eval_every above the run's total_timesteps is lowered to fit it
    (``_fit_eval_every``), with a note."""
    from temporl_jax.agents import get_algorithm

    own = dict(spec.agent.get(algo, {}), **((variant or {}).get("agent") or {}).get(algo, {}))
    fields = {name: getattr(spec, key) for key, (name, _) in CONFIG_FIELDS.items() if getattr(spec, key) is not None}
    if variant is not None and variant.get("steps") is not None:
        fields["total_timesteps"] = variant["steps"]
    cfg = get_algorithm(algo).Config(**dict(fields, **own))
    notes = []
    if algo == "sac" and "eval_every" not in own and _count(cfg.eval_every) and _count(cfg.steps_per_iteration):
        vec = cfg.steps_per_iteration
        if cfg.eval_every % vec:
            rounded = max(vec, cfg.eval_every // vec * vec)
            notes.append(f"eval_every {cfg.eval_every} -> {rounded} (a multiple of num_envs * train_freq = {vec})")
            cfg = cfg.replace(eval_every=rounded)
    fitted = None
    if _count(cfg.total_timesteps) and _count(cfg.eval_every) and cfg.total_timesteps < cfg.eval_every:
        # A budget below the evaluation interval (--steps 2000 under quick's
        # 3000) was refused; now the interval is lowered to fit the run.
        fitted = _fit_eval_every(cfg.total_timesteps, cfg.steps_per_iteration)
        notes.append(f"eval_every {cfg.eval_every:,} -> {fitted:,} (to fit the run's {cfg.total_timesteps:,} steps)")
        cfg = cfg.replace(eval_every=fitted)
    try:
        cfg.validate()
    except (TypeError, ValueError) as e:
        if fitted is not None and cfg.total_timesteps < cfg.steps_per_iteration:
            # what the fitted interval's error would hide: no whole iteration fits the budget
            raise ValueError(f"{algo}: {cfg.total_timesteps:,} steps are fewer than one training iteration of "
                             f"{cfg.steps_per_iteration:,} env steps; ask for at least that many (--steps)") from None
        flags = [flag for key, (name, flag) in CONFIG_FIELDS.items()
                 if str(e).startswith(name) and name not in own and getattr(spec, key) is not None]
        raise ValueError(f"{algo}: {e}" + (f" ({flags[0]})" if flags else "")) from None
    return cfg, notes


def check_env(spec: Spec, variant: dict | None = None):
    """Check the env settings as ``temporl_jax.make`` will use them, without
    building a pulse model (with ``variant``: the spec's env updated by the
    variant's): the sweep's own rules first (reward coefficients come from
    --coefs, the observation from the variant), then every env id of the grid
    through ``temporl_jax.check_make_args``, make's own rules (parameter
    ranges, observation options, measured spectrum files, parity), so that a
    value make() would refuse, or one it accepts but the physics cannot hold,
    is refused before config.json is written."""
    import temporl_jax

    env = dict(spec.env, **(variant or {}).get("env", {}))
    for k in ("reward_coefficients", "c1", "c2"):
        if k in env:
            raise ValueError(f"env.{k}: set reward coefficients with --coefs, not --env")
    if "observation" in env:
        raise ValueError("env.observation: the observation comes with the environment id (a variant's obs), "
                         "not --env")
    for k in ("parity", "full_info"):
        if k in env and not isinstance(env[k], bool):
            raise ValueError(f"env.{k} must be true or false, got {env[k]!r}")
    if "spectrum" in env:
        raise ValueError("env.spectrum: give measured files as spectrum_path=... and gain_path=...")
    for mdp in spec.mdps:
        env_id = env_id_of(mdp, (variant or {}).get("obs", "knobs"))
        try:
            temporl_jax.check_make_args(env_id, **env)
        except TypeError as e:  # a keyword make() does not take
            raise ValueError(f"env: {e}") from None
        except ValueError as e:
            raise ValueError(f"env ({env_id}): {e}") from None
