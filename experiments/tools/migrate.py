"""Bring result folders written by earlier versions up to ``folder.FORMAT_VERSION``.

    python -m experiments.tools.migrate results            # every result folder below results/
    python -m experiments.tools.migrate runs/quick --check # say what would change, write nothing

Readers accept one format only (``experiments.engine.folder``); what older
folders lacked is filled in here once, so no reader carries a branch for it:

- sweep folders (config.json): ``format_version``; each group's
  ``config.gamma``, which held its Config's default (0.99) where the rows
  trained another, becomes the gamma of its rows (their list where a batch
  trained several: ``folder.trained_gamma``, version 3); in each done.json,
  ``diverged_at`` (from the run CSVs, as the summary used to derive it) and
  ``machine`` (the folder's creating machine, where every group of a folder
  without it trained), which summary.json's rows then quote too;
- robust-control folders (policies/*.json): ``format_version``;
- baselines folders (runs/<start set>/*.json): ``format_version``.

Nothing else in a file changes (its keys keep their order). Every file is
rewritten atomically; a folder already at the version is left untouched, so
running it twice changes nothing.
"""

from __future__ import annotations

import glob
import os

import numpy as np

from experiments.engine import folder
from temporl_jax.runtime.arguments import ArgumentParser
from temporl_jax.runtime.files import read_json, write_json

MACHINE_KEYS = ("backend", "cpu_count", "jax")


def _diverged_from_csvs(done: dict, gdir: str) -> list:
    out = []
    for i, (g, s) in enumerate(done["rows"]):
        path = os.path.join(gdir, folder.RUNS, folder.run_csv_name(g, s))
        if os.path.exists(path):
            out.append(folder.diverged_at({k: v[None] for k, v in folder.read_csv(path).items()})[0])
        else:  # no CSV: a run whose final metrics are not finite diverged in its last chunk
            final = np.asarray([v[i] for v in done["final"].values()], np.float64)
            out.append(None if np.all(np.isfinite(final)) else int(done.get("chunks", 0)))
    return out


def _sweep_changes(out: str) -> dict:
    """{path: new content} for a sweep folder below the current version."""
    cfg_path = os.path.join(out, folder.CONFIG)
    cfg = read_json(cfg_path)
    if cfg.get("format_version") == folder.FORMAT_VERSION:
        return {}
    groups = [folder.with_trained_gamma(g) if isinstance(g, dict) else g for g in cfg.get("groups", [])]
    changes = {cfg_path: dict(cfg, **({"groups": groups} if "groups" in cfg else {}),
                              format_version=folder.FORMAT_VERSION)}
    env = cfg.get("environment") or {}
    for g in cfg.get("groups", []):
        gdir = folder.group_dir(out, g["name"])
        path = os.path.join(gdir, folder.DONE)
        if not os.path.exists(path):
            continue
        done = read_json(path)
        if "diverged_at" not in done:
            done["diverged_at"] = _diverged_from_csvs(done, gdir)
        if not done.get("machine"):
            done["machine"] = {k: env.get(k) for k in MACHINE_KEYS if k in env}
        changes[path] = dict(done, format_version=folder.FORMAT_VERSION)
    summary_path = os.path.join(out, folder.SUMMARY)
    if os.path.exists(summary_path):  # its rows quote each group's machine, as done.json now has it
        rows = read_json(summary_path)
        machines = {os.path.basename(os.path.dirname(p)): d["machine"] for p, d in changes.items() if "machine" in d}
        if any(not r.get("machine") for r in rows):
            changes[summary_path] = [dict(r, machine=r.get("machine") or machines.get(r["group"])
                                          or {k: env.get(k) for k in MACHINE_KEYS if k in env}) for r in rows]
    return changes


def _version_changes(paths) -> dict:
    """The files among ``paths`` below the current version, with it set."""
    changes = {}
    for path in paths:
        data = read_json(path)
        if data.get("format_version") != folder.FORMAT_VERSION:
            changes[path] = dict(data, format_version=folder.FORMAT_VERSION)
    return changes


def _robust_changes(out: str) -> dict:
    return _version_changes(sorted(glob.glob(os.path.join(out, "policies", "*.json"))))


def _baselines_changes(out: str) -> dict:
    return _version_changes(sorted(glob.glob(os.path.join(out, "runs", "*", "*.json"))))


def _drift_changes(out: str) -> dict:
    return _version_changes(sorted(glob.glob(os.path.join(out, "units", "*", "*.json"))))


def result_folders(root: str) -> list[tuple[str, str]]:
    """(kind, path) of every result folder at or below ``root``: "sweep"
    (config.json), "drift" (units/<controller>/*.json; its policies/ holds
    policy exports), "robust" (policies/) or "baselines" (runs/<set>/*.json)."""
    found = []
    for d, subdirs, files in os.walk(root):
        subdirs[:] = sorted(s for s in subdirs if s not in (folder.CKPT, folder.FIGURES))
        if folder.CONFIG in files:
            found.append(("sweep", d))
        elif glob.glob(os.path.join(d, "units", "*", "*.json")) and folder.SUMMARY in files:
            found.append(("drift", d))
        elif os.path.isdir(os.path.join(d, "policies")) and folder.SUMMARY in files:
            found.append(("robust", d))
        elif glob.glob(os.path.join(d, "runs", "*", "*.json")) and folder.SUMMARY in files:
            found.append(("baselines", d))
    return found


def migrate(root: str, *, write: bool = True, log=print) -> int:
    """Migrate every result folder below ``root``; returns the files changed (or that would be)."""
    kinds = {"sweep": _sweep_changes, "robust": _robust_changes, "baselines": _baselines_changes,
             "drift": _drift_changes}
    n = 0
    for kind, path in result_folders(root):
        changes = kinds[kind](path)
        for p, data in changes.items():
            if write:
                write_json(p, data)
        if changes:
            log(f"[migrate] {path} ({kind}): {len(changes)} file(s) {'rewritten' if write else 'to rewrite'}")
        n += len(changes)
    return n


def main(argv=None) -> int:
    p = ArgumentParser(prog="python -m experiments.tools.migrate", description=__doc__.split("\n\n")[0])
    p.add_argument("roots", nargs="+", metavar="DIR", help="result folders, or folders holding them")
    p.add_argument("--check", action="store_true", help="say what would change; write nothing (exit 1 if anything)")
    args = p.parse_args(argv)
    n = sum(migrate(r, write=not args.check) for r in args.roots)
    print(f"[migrate] {n} file(s) {'to rewrite' if args.check else 'rewritten'}")
    return 1 if args.check and n else 0


if __name__ == "__main__":
    raise SystemExit(main())
