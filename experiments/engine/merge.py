"""Bring groups trained in other sweep folders into one, then rebuild its summary.

    python -m experiments.merge runs/device/paper-mdp1/* --into results/paper-mdp1
    python -m experiments.report results/paper-mdp1

A grid's groups need not train in one process: `python -m experiments.sweep
... --only GROUP --out ELSEWHERE` trains one of them into a folder of its own
(several side by side on one GPU: experiments/tools/device_grid.sh). This copies
every finished group of each source folder (its done.json, group.json and run
CSVs; checkpoints only with --with-checkpoints) into the destination, where

- the destination's config.json has a group of that name, and the source's
  config.json describes it identically (algorithm, environment, agent
  config, batch rows): a group trained with other settings is refused;
- the destination has not finished it itself (kept, and said so).

The destination is locked meanwhile (a sweep running in it must be stopped
first: it would not see the merged groups and train them again). Its
summary.json is then rewritten from all its finished groups; the report is
`python -m experiments.report` as usual. Each group's done.json says where
it trained (its ``machine``), so the report gives every group's machine.
"""

from __future__ import annotations

import os
import shutil
from types import SimpleNamespace

from experiments.engine import folder, summary
from experiments.engine.folder import FolderLock
from temporl_jax.runtime.arguments import ArgumentParser
from temporl_jax.runtime.files import remove_temporaries


def _group_entries(out: str) -> dict:
    """{name: entry} of a sweep folder's config.json (``folder.read_config``
    checks every name: it becomes a path, and ``../../x`` would lead a copy or
    a delete outside the folder)."""
    try:
        return {g["name"]: g for g in folder.read_config(out)["groups"]}
    except FileNotFoundError as e:
        raise ValueError(str(e)) from None


def _copy_group(src: str, dst: str, with_checkpoints: bool):
    """Copy into a temporary folder, then rename: an interrupted merge leaves no half group
    (done.json, which marks a group finished, is only ever in a complete copy)."""
    tmp = dst + ".tmp-merge"
    shutil.rmtree(tmp, ignore_errors=True)
    ignore = None if with_checkpoints else shutil.ignore_patterns(folder.CKPT)
    shutil.copytree(src, tmp, ignore=ignore)
    if os.path.exists(dst):  # an unfinished group of the destination's own: replaced by the finished one
        shutil.rmtree(dst)
    os.replace(tmp, dst)


def merge(sources: list[str], into: str, *, with_checkpoints: bool = False, log=print) -> list[dict]:
    """Merge the finished groups of ``sources`` into ``into``; returns its new summary rows."""
    want = _group_entries(into)
    lock = FolderLock(into)
    lock.acquire()
    try:
        remove_temporaries(into)
        groups_dir = os.path.join(into, folder.GROUPS)
        for name in os.listdir(groups_dir) if os.path.isdir(groups_dir) else ():
            if name.endswith(".tmp-merge"):  # of a merge interrupted mid-copy
                shutil.rmtree(os.path.join(groups_dir, name))
        for src in sources:
            have = _group_entries(src)
            for name, entry in have.items():
                gsrc = folder.group_dir(src, name)
                if not folder.is_finished(src, name):
                    continue
                if name not in want:
                    raise ValueError(f"{src}: group {name} is not a group of {into} (its groups: {sorted(want)})")
                if entry != want[name]:
                    diff = sorted(k for k in set(entry) | set(want[name]) if entry.get(k) != want[name].get(k))
                    raise ValueError(f"{src}: group {name} was trained with other settings than {into}'s "
                                     f"(differing in {diff}); not merged")
                gdst = folder.group_dir(into, name)
                if folder.is_finished(into, name):
                    log(f"[merge] {name}: finished in {into} already, kept")
                    continue
                os.makedirs(os.path.dirname(gdst), exist_ok=True)
                _copy_group(gsrc, gdst, with_checkpoints)
                log(f"[merge] {name}: from {src}")
        groups = [SimpleNamespace(name=n) for n in want]  # config order, as the sweep writes it
        results = {n: folder.read_done(folder.group_dir(into, n)) for n in want if folder.is_finished(into, n)}
        rows = summary.write_summary(into, groups, results)
        log(f"[merge] {os.path.join(into, 'summary.json')}: {len(rows)} rows from {len(results)} of {len(want)} groups")
        return rows
    finally:
        lock.release()


def main(argv=None) -> int:
    p = ArgumentParser(prog="python -m experiments.merge", description=__doc__.split("\n\n")[0])
    p.add_argument("sources", nargs="+", metavar="SRC", help="sweep folders holding finished groups")
    p.add_argument("--into", required=True, metavar="DIR", help="the sweep folder they belong to")
    p.add_argument("--with-checkpoints", action="store_true",
                   help="copy the groups' checkpoints too (the report's test-time figure loads the best agent's)")
    args = p.parse_args(argv)
    try:
        merge(args.sources, args.into, with_checkpoints=args.with_checkpoints)
    except ValueError as e:  # FolderLocked is one: a sweep holds the folder
        p.error(str(e))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
