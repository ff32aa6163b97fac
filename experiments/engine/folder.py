"""A sweep's results folder: its layout, its files and their format version.

Every path of a sweep folder is made here, and every name read from one of
its files is checked to be a plain name on the way (``files.inside``)::

    config.json                  the resolved sweep, versions, format_version
    sweep.lock                   the running sweep's pid and host (``FolderLock``)
    summary.json, report.md      one row per (algo, mdp, c, gamma); the report
    x_star.json                  x*(xi) of each group's laser (a cache)
    figures/                     the report's figures
    groups/<name>/group.json     batch layout: (gamma, seed) of every row, padding
    groups/<name>/runs/*.csv     per-run metrics, a row per evaluation
    groups/<name>/ckpt/          orbax checkpoints of the whole batch
    groups/<name>/done.json      final metrics of every run; marks the group finished

``FORMAT_VERSION`` is written into config.json and done.json and checked by
every reader (``read_config``, ``read_done``): the versions of ``READ_VERSIONS``
are read (a version-2 config.json as version 3, ``read_config``), another is
refused with the version it has and the ones expected. Also here: the run
CSV format, the folder lock, discovery of trained policies in folders, and
the best agent of a finished grid.
"""

from __future__ import annotations

import glob
import json
import os

import numpy as np

from temporl_jax.runtime.files import fmt_number, inside, read_json, write_json

# 1: before the version was read; 2: the compatibility branches gone (folders migrated); 3: a group's stored
# config says the gamma it trained with (``trained_gamma``; 2 kept its Config's default there, 0.99, and the
# real one in the rows only)
FORMAT_VERSION = 3
READ_VERSIONS = (2, 3)

CONFIG, SUMMARY, REPORT, LOCK, X_STAR = "config.json", "summary.json", "report.md", "sweep.lock", "x_star.json"
GROUPS, LAYOUT, RUNS, CKPT, DONE, FIGURES = "groups", "group.json", "runs", "ckpt", "done.json", "figures"
# a finished group's policy export (temporl_jax.agents.export: kilobytes, committed where ckpt/ is not)
POLICY = "policy"


class FormatError(ValueError):
    """A results file of another format version, or not the JSON expected; names the file."""


def read_versioned(path: str, what: str) -> dict:
    """A JSON object of a format version this code reads (``READ_VERSIONS``); FormatError naming ``path`` otherwise."""
    try:
        data = read_json(path)
    except FileNotFoundError:
        raise
    except (OSError, ValueError) as e:
        raise FormatError(f"{path}: not a readable {what} ({type(e).__name__}: {e})") from None
    if not isinstance(data, dict):
        raise FormatError(f"{path}: a {what} is a JSON object, got {type(data).__name__}")
    version = data.get("format_version")
    if isinstance(version, bool) or version not in READ_VERSIONS:
        raise FormatError(f"{path}: format_version {version!r}, this code reads "
                          f"{' or '.join(map(str, READ_VERSIONS))} "
                          "(python -m experiments.tools.migrate FOLDER brings an older folder up to date)")
    return data


def trained_gamma(rows):
    """The gamma a group's stored config names, from its rows [(gamma, seed), ...]: their one gamma, or the
    list of them in row order where one batch trained several (each row its own; the Config's default unused)."""
    gammas = list(dict.fromkeys(float(g) for g, _ in rows))
    return gammas[0] if len(gammas) == 1 else gammas


def with_trained_gamma(entry: dict) -> dict:
    """A config.json group entry whose config says the gamma(s) its rows trained with (version 3)."""
    config = entry.get("config")
    if not isinstance(config, dict) or "gamma" not in config or not isinstance(entry.get("rows"), list):
        return entry
    return dict(entry, config=dict(config, gamma=trained_gamma(entry["rows"])))


def group_dir(out: str, name: str) -> str:
    return inside(out, GROUPS, name, what=f"{out}: group")


def done_path(out: str, name: str) -> str:
    return os.path.join(group_dir(out, name), DONE)


def ckpt_dir(out: str, name: str) -> str:
    return os.path.join(group_dir(out, name), CKPT)


def run_csv(out: str, name: str, gamma: float, seed: int) -> str:
    return os.path.join(group_dir(out, name), RUNS, run_csv_name(gamma, seed))


def is_finished(out: str, name: str) -> bool:
    return os.path.exists(done_path(out, name))


def read_config(out: str) -> dict:
    path = os.path.join(out, CONFIG)
    if not os.path.exists(path):
        raise FileNotFoundError(f"{out} has no {CONFIG}: not a sweep folder (python -m experiments.sweep writes it)")
    cfg = read_versioned(path, "sweep config")
    groups = cfg.get("groups")
    if not isinstance(groups, list) or not all(isinstance(g, dict) for g in groups):
        raise FormatError(f"{path}: 'groups' must be a list of group entries")
    for g in groups:
        inside(out, GROUPS, g.get("name"), what=f"{path}: group name")
    if cfg["format_version"] == 2:  # read as version 3: each group's config.gamma was its Config's default
        try:
            cfg = dict(cfg, groups=[with_trained_gamma(g) for g in groups])
        except (TypeError, ValueError):
            raise FormatError(f"{path}: a group's 'rows' are not [gamma, seed] pairs") from None
    return cfg


def write_config(out: str, data: dict):
    write_json(os.path.join(out, CONFIG), dict(data, format_version=FORMAT_VERSION))


def config_differences(old: dict, new: dict) -> list[str]:
    """What differs between a stored config.json and this sweep: spec fields,
    else group fields. A group config stored without a field that this sweep
    has at its default counts as the same (a field added to a Config since;
    ``agents.checkpoint.stored_config``)."""
    from temporl_jax.agents import checkpoint, get_algorithm

    old_spec, old_groups = old.get("spec") or {}, old.get("groups") or []
    diff = sorted(k for k in set(old_spec) | set(new["spec"]) if old_spec.get(k) != new["spec"].get(k))
    if diff or len(old_groups) != len(new["groups"]):
        return diff or ["groups"]
    for og, ng in zip(old_groups, new["groups"]):
        nc = ng["config"]
        try:
            oc = checkpoint.stored_config(get_algorithm(ng["algo"]).Config, dict(og.get("config") or {}))
        except ValueError:
            oc = dict(og.get("config") or {})
        diff += [f"{ng['name']}.{k}" for k in sorted(set(og) | set(ng)) if k != "config" and og.get(k) != ng.get(k)]
        diff += [f"{ng['name']}.config.{k}" for k in sorted(set(oc) | set(nc)) if oc.get(k) != nc.get(k)]
    return diff


def read_done(gdir: str) -> dict:
    """A finished group's done.json (``gdir``: ``group_dir(out, name)``)."""
    return read_versioned(os.path.join(gdir, DONE), "finished group (done.json)")


def write_done(gdir: str, result: dict):
    """done.json, written last: it marks the group finished."""
    write_json(os.path.join(gdir, DONE), dict(result, format_version=FORMAT_VERSION))


def read_summary(out: str) -> list:
    path = os.path.join(out, SUMMARY)
    try:
        rows = read_json(path)
    except ValueError as e:
        raise FormatError(f"{path}: not readable JSON ({e})") from None
    if not isinstance(rows, list):
        raise FormatError(f"{path}: a summary is a list of rows, got {type(rows).__name__}")
    return rows


def latest_checkpoint(ckpt: str) -> int:
    """Chunks done in an orbax directory (finished step folders are plain integers)."""
    if not os.path.isdir(ckpt):
        return 0
    return max((int(d) for d in os.listdir(ckpt) if d.isdigit()), default=0)


def resume_step(ckpt: str) -> int:
    """The chunk a resume restores: the newest step whose checksums match (or
    that has none recorded), as ``agents.checkpoint.restore_intact`` picks it;
    0 where no step is left (a broken newer one is set aside by the runner)."""
    from temporl_jax.agents.checkpoint import UNRECORDED, verify_checksums

    if not os.path.isdir(ckpt):
        return 0
    for step in sorted((int(d) for d in os.listdir(ckpt) if d.isdigit()), reverse=True):
        if verify_checksums(ckpt, step) in (None, UNRECORDED):
            return step
    return 0


def has_checkpoint(ckpt: str) -> bool:
    return os.path.isdir(ckpt) and any(n.isdigit() for n in os.listdir(ckpt))


# --------------------------------------------------------------------------
# Run CSVs
# --------------------------------------------------------------------------


def run_csv_name(gamma: float, seed: int) -> str:
    return f"gamma{fmt_number(float(gamma))}_seed{int(seed)}.csv"


def diverged_at(metrics: dict) -> list:
    """Per run (row of the (runs, chunks) arrays): the 1-based chunk at which
    a metric first became NaN or infinite, or None where all stayed finite."""
    bad = None
    for v in metrics.values():
        v = np.asarray(v)
        if v.dtype.kind == "f":
            bad = ~np.isfinite(v) if bad is None else bad | ~np.isfinite(v)
    if bad is None:
        return [None] * len(np.asarray(next(iter(metrics.values()))))
    return [int(np.argmax(r)) + 1 if r.any() else None for r in bad]


def metrics_csv(metrics: dict, row: int) -> str:
    """One run's time series: a row per evaluation, ``chunk`` and
    ``env_steps`` first, then every metric in alphabetical order; a run
    that diverged (``diverged_at``) has a last column ``diverged``, 0 before
    that chunk and 1 from it on. ``metrics`` maps names to arrays shaped
    (runs, chunks)."""
    names = ["env_steps"] + sorted(k for k in metrics if k != "env_steps")
    n = metrics["env_steps"].shape[1]
    at = diverged_at({k: np.asarray(v)[row: row + 1] for k, v in metrics.items()})[0]
    lines = [",".join(["chunk"] + names + (["diverged"] if at else []))]
    for t in range(n):
        vals = [str(t + 1)]
        for k in names:
            v = np.asarray(metrics[k][row, t])
            vals.append(str(int(v)) if v.dtype.kind in "iub" else repr(float(v)))
        lines.append(",".join(vals + ([str(int(t + 1 >= at))] if at else [])))
    return "\n".join(lines) + "\n"


def read_csv(path: str) -> dict:
    """A run CSV as {column: float64 array}; FormatError naming the file and line otherwise."""
    with open(path) as f:
        header = f.readline().strip().split(",")
        data = []
        for n, line in enumerate(f, 2):
            if line.strip():
                values = line.strip().split(",")
                try:
                    if len(values) != len(header):
                        raise ValueError(f"{len(values)} values for {len(header)} columns")
                    data.append([float(x) for x in values])
                except ValueError as e:
                    raise FormatError(f"{path}, line {n}: not a run CSV row ({e})") from None
    arr = np.asarray(data, dtype=np.float64).reshape(-1, len(header))
    return {h: arr[:, i] for i, h in enumerate(header)}


# --------------------------------------------------------------------------
# An exclusive lock on a results folder
# --------------------------------------------------------------------------


# FolderLock lives in temporl_jax.runtime.files since the control loop locks its shot
# log with it too (issue 34); these names stay importable from here
from temporl_jax.runtime.files import _NO_LINKS, FolderLock, FolderLocked, _process_start  # noqa: E402,F401


# --------------------------------------------------------------------------
# Trained policies in folders, and the best agent of a grid
# --------------------------------------------------------------------------


class Policy:
    """One trained policy: some seeds of one checkpoint (one gamma of a sweep group)."""

    def __init__(self, label, ckpt, rows=None, gamma=None, group=None, seeds=None):
        self.label, self.ckpt, self.rows, self.gamma, self.group = label, ckpt, rows, gamma, group
        self.seeds = seeds  # the training seeds of ``rows`` (the sweep group's), None: unknown

    def __repr__(self):
        return f"Policy({self.label!r}, {self.ckpt!r}, rows={self.rows})"


def _policies_of_ckpt(ckpt: str) -> list[Policy]:
    """The policies of one checkpoint folder: per gamma of its sweep group
    (group.json beside it), else all its seeds as one."""
    ckpt = os.path.normpath(ckpt)
    parent = os.path.dirname(ckpt)
    name = os.path.basename(parent) if os.path.basename(ckpt) == CKPT else os.path.basename(ckpt)
    layout = os.path.join(parent, LAYOUT)
    if os.path.basename(ckpt) != CKPT or not os.path.exists(layout):
        return [Policy(name, ckpt, group=name)]
    rows = [tuple(r) for r in read_json(layout)["rows"]]  # the real runs, first in the batch (then padding)
    gammas = sorted({g for g, _ in rows})
    out = []
    for g in gammas:
        idx = [i for i, (gg, _) in enumerate(rows) if gg == g]
        label = name if len(gammas) == 1 else f"{name}_gamma{g:g}"
        out.append(Policy(label, ckpt, rows=idx, gamma=g, group=name, seeds=[int(rows[i][1]) for i in idx]))
    return out


def checkpoints_in(path: str) -> list[str]:
    """The checkpoint folders a path means: a sweep folder (every ``groups/*/ckpt``
    holding a step), a group folder (its ``ckpt``) or a checkpoint folder."""
    p = os.path.normpath(path)
    if os.path.isdir(os.path.join(p, GROUPS)):
        return sorted(d for d in glob.glob(os.path.join(p, GROUPS, "*", CKPT)) if has_checkpoint(d))
    if has_checkpoint(os.path.join(p, CKPT)):
        return [os.path.join(p, CKPT)]
    if has_checkpoint(p):
        return [p]
    raise FileNotFoundError(f"{p}: no checkpoint (expected a sweep folder with groups/*/ckpt, a group "
                            "folder with ckpt/, or a checkpoint folder)")


def checkpoint_meta(ckpt: str) -> dict:
    """The run metadata (algo, env_id, num_seeds, ...) of the newest step of
    a checkpoint folder whose metadata reads, without restoring its states;
    ``CheckpointError`` naming the folder and each step's problem otherwise."""
    from temporl_jax.agents import checkpoint as ck

    if not has_checkpoint(ckpt):
        raise FileNotFoundError(f"{ckpt}: no checkpoint (no step folder)")
    mngr = ck.manager(ckpt, None, read_only=True)
    problems = []
    try:
        for step in sorted(mngr.all_steps(), reverse=True):
            try:
                meta = ck.restore_meta(mngr, step)
            except Exception as e:  # any unreadable step: the next older one
                problems.append(f"step {step}: {type(e).__name__}")
                continue
            if isinstance(meta, dict) and isinstance(meta.get("num_seeds"), int):
                return meta
            problems.append(f"step {step}: metadata without num_seeds")
    finally:
        mngr.close()
    raise ck.CheckpointError(f"{ckpt}: no readable checkpoint" + (f" ({'; '.join(problems)})" if problems else
                                                                  " (its step folders hold no orbax step)"))


def discover(paths) -> list[Policy]:
    """The policies in ``paths`` (see ``checkpoints_in``), one per gamma of a
    sweep group; two with one label are refused (their results would share a file)."""
    found = [q for p in paths for c in checkpoints_in(p) for q in _policies_of_ckpt(c)]
    labels = [q.label for q in found]
    dup = sorted({x for x in labels if labels.count(x) > 1})
    if dup:
        raise ValueError(f"two policies are both called {dup}: give folders with different names")
    return found


def best_agent(out: str, rows: list[dict], mdp: int):
    """(summary row, batch index, seed, done.json) of the best agent on ``mdp``
    (best median over seeds, then that group's best finite seed), or None."""
    metric, lower = ("x_T", False) if mdp == 2 else ("l1_T", True)
    cands = [r for r in rows if r["mdp"] == mdp and r.get(f"{metric}_median") is not None]
    if not cands:
        return None
    row = (min if lower else max)(cands, key=lambda r: r[f"{metric}_median"])
    done = read_done(group_dir(out, row["group"]))
    idx = [i for i, (g, _) in enumerate(done["rows"]) if g == row["gamma"]]
    finals = np.asarray([done["final"][metric][i] for i in idx], np.float64)
    finals = np.where(np.isfinite(finals), finals, np.inf if lower else -np.inf)  # never a diverged seed
    i = idx[int(np.argmin(finals) if lower else np.argmax(finals))]
    return row, i, done["rows"][i][1], done


def training_of(ckpt: str, gamma, seeds) -> tuple[float | None, dict | None]:
    """What the sweep group that wrote ``ckpt`` recorded of its training: the
    wall time (done.json, summed over resumes; None where unfinished or not a
    sweep's) and the curves of the given seeds at ``gamma`` from its run CSVs
    ({"env_steps": [...], "x_T": [[...] per seed], "fwhm_T": ...}; None where
    a CSV is missing or the seeds' evaluations differ in steps)."""
    gdir = os.path.dirname(os.path.normpath(ckpt))
    wall = None
    if os.path.exists(os.path.join(gdir, DONE)):
        w = read_done(gdir).get("wall_s")
        wall = None if w is None else float(w)
    if gamma is None:  # not a sweep group's policy (discover() gives those their gamma)
        return wall, None
    curves = {"env_steps": None, "x_T": [], "fwhm_T": []}
    for s in seeds:
        path = os.path.join(gdir, RUNS, run_csv_name(gamma, s))
        if not os.path.exists(path):
            return wall, None
        table = read_csv(path)
        steps = [int(v) for v in table["env_steps"]]
        if curves["env_steps"] is not None and steps != curves["env_steps"]:
            return wall, None
        curves["env_steps"] = steps
        for k in ("x_T", "fwhm_T"):
            curves[k].append([float(v) for v in table[k]])
    return wall, curves


def write_policy_export(gdir: str, res, multi):
    """``<group>/policy``: the policy export of every batch row (as the
    checkpoint's rows). One process holds all rows' states only when it is
    the only one; otherwise the export is read back from the checkpoint."""
    from temporl_jax.agents import export

    out = os.path.join(gdir, POLICY)
    if multi is None:
        export.write_export(out, states=res.states, meta=res.meta, trainer=res.trainer, env=res.env,
                            env_params=res.env_params, step=res.chunks_done)
    else:
        export.export_policy(os.path.join(gdir, CKPT), out)
