"""What every study's units share: their keys, their cache, their starts and their policies.

A study (``experiments.studies.*``) is a set of *units*, each one JSON file holding the *spec* it was computed
from and its result; a rerun reuses every unit whose file holds the same spec, so an interrupted study resumes
where it stopped and a changed setting recomputes only the units it touches. This module is that harness:

- ``unit_key(seed, name)``: a unit's PRNG key, a pure function of the study's seed and the unit's name
  (the crc32 of the name folded into ``key(seed)``), so a unit draws the same numbers whichever others run;
- ``unit_path`` / ``stored_unit`` / ``write_unit`` / ``cached_unit``: where a unit lives (every name checked
  to stay inside the study's folder), the stored unit of a spec (None where missing, cut short by a kill, of
  a format version this code does not read, or of another spec), its atomic write with the format version,
  and the two together (the stored unit, else computed and written);
- ``clipped_starts`` / ``reset_starts``: starts in the knob cube, drawn from a unit key;
- ``policy_specs`` (``DIR[:SEED]`` on a command line), ``policies_in`` (checkpoint folders and policy
  exports) and ``load_run``: the RL policies a study runs;
- ``write_study``, ``study_main``: a study's summary and report from its units, and its command once its
  arguments are parsed.
"""

from __future__ import annotations

import os
import zlib

from experiments.engine import folder
from temporl_jax.runtime.files import inside, write_json

__all__ = ["unit_key", "unit_path", "stored_unit", "write_unit", "cached_unit", "clipped_starts", "reset_starts",
           "policy_specs", "policies_in", "load_run", "write_study", "study_main"]


def unit_key(seed: int, name: str):
    """The PRNG key of the unit ``name`` of a study seeded ``seed``."""
    import jax

    return jax.random.fold_in(jax.random.key(seed), zlib.crc32(name.encode()) & 0x7FFFFFFF)


def unit_path(out: str, *names: str) -> str:
    """``out/names...``, each name one plain path component (``runtime.files.inside``)."""
    return inside(out, *names, what="unit")


def stored_unit(path: str, spec: dict) -> dict | None:
    """The unit stored at ``path`` when it was computed from ``spec``, else None (module docstring)."""
    if not os.path.exists(path):
        return None
    try:
        data = folder.read_versioned(path, "unit")
    except (folder.FormatError, OSError):  # cut short by a kill, or an older version: computed again
        return None
    return data if data.get("spec") == spec else None


def write_unit(path: str, data: dict) -> None:
    """``data`` written atomically at ``path`` with the format version ``stored_unit`` reads."""
    write_json(path, dict(data, format_version=folder.FORMAT_VERSION))


def cached_unit(path: str, spec: dict, compute) -> dict:
    """The unit of ``spec`` at ``path``: the stored one (``stored_unit``), else ``compute()`` (the unit's
    dict, its spec in it) written there (``write_unit``)."""
    data = stored_unit(path, spec)
    if data is None:
        data = compute()
        write_unit(path, data)
    return data


def clipped_starts(n: int, seed: int, name: str = "starts", std: float = 0.1):
    """``n`` starts (n, 3) float32: 0.5 + ``std`` eps per knob, eps standard normal from ``unit_key(seed,
    name)``, clipped into the cube (std 0.1: narrower than the agents' rho_0, whose variance is 0.1)."""
    import jax
    import jax.numpy as jnp

    return jnp.clip(0.5 + std * jax.random.normal(unit_key(seed, name), (n, 3), jnp.float32), 0.0, 1.0)


def reset_starts(env, params, n: int, seed: int, name: str):
    """``n`` starts from the env's own ``reset_env`` under ``params``, one key each from ``unit_key(seed,
    name)``: the agents' episode starts."""
    import jax

    keys = jax.random.split(unit_key(seed, name), n)
    return jax.vmap(env.reset_env, in_axes=(0, None))(keys, params)[0]


def policy_specs(specs, flag: str = "--policies") -> list[tuple[str, int | None]]:
    """``DIR[:SEED]`` -> [(checkpoint folder, seed index or None)], one per checkpoint folder DIR means
    (``folder.checkpoints_in``); FileNotFoundError for a DIR without one, ValueError naming ``flag`` for a
    negative seed index (``agents.loading.split_seed_index``)."""
    from temporl_jax.agents.loading import split_seed_index

    out = []
    for spec in specs:
        try:
            path, seed = split_seed_index(spec)
        except ValueError as e:
            raise ValueError(f"{flag} {e}") from None
        out += [(ckpt, seed) for ckpt in folder.checkpoints_in(path)]
    return out


def policies_in(paths) -> list[folder.Policy]:
    """The policies of ``paths``: a policy export (a folder with policy.json, every seed of it) is one policy
    labelled by its folder's name; every other path is a checkpoint folder (``folder.discover``)."""
    from temporl_jax.agents import export

    exports = [p for p in paths if export.is_export(p)]
    found = [folder.Policy(os.path.basename(os.path.normpath(p)), p, group=os.path.basename(os.path.normpath(p)))
             for p in exports]
    return found + folder.discover([p for p in paths if p not in exports])


def load_run(policy: folder.Policy):
    """The ``runner.LoadedRun`` of a policy (an export's every seed, or its checkpoint's newest intact step);
    FileNotFoundError or ValueError naming the policy where it cannot be read."""
    from temporl_jax.agents import export, runner

    try:
        if export.is_export(policy.ckpt):
            return export.load_export_run(policy.ckpt)
        return runner.load_run(policy.ckpt)
    except (FileNotFoundError, ValueError) as e:  # CheckpointError / ExportError: ValueErrors
        raise (FileNotFoundError if isinstance(e, FileNotFoundError) else ValueError)(
            f"policy {policy.label} ({policy.ckpt}): {e}") from e


def write_study(args, report, results: list[dict], ks, prog: str) -> list[dict]:
    """A study's ``summary.json`` (``report.summary_rows`` of its units after each k of ``ks`` shots) and its
    report (``report.write_report``, naming the command ``prog`` with ``args.argv``); returns the rows."""
    rows = report.summary_rows(results, ks)
    write_json(os.path.join(args.out, folder.SUMMARY), rows)
    report.write_report(args.out, rows, results, command=" ".join([prog, *args.argv]))
    return rows


def study_main(args, run_study, name: str) -> int:
    """A study's command after its arguments parsed: the CPU set up, ``run_study(args, log=...)`` (its rows),
    a missing folder or a bad value from it argparse's one-line exit 2 (``args.parser``)."""
    import sys

    from temporl_jax.runtime.cpu import configure_cpu

    configure_cpu()
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # BO's LAPACK beside XLA on a small CPU
    log = (lambda m: None) if args.no_progress else (lambda m: print(m, file=sys.stderr, flush=True))
    try:
        rows = run_study(args, log=log)
    except (FileNotFoundError, ValueError) as e:
        args.parser.error(str(e))
    print(f"[{name}] {len(rows)} rows in {os.path.join(args.out, folder.SUMMARY)}")
    return 0
