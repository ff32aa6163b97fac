"""experiments/report.py's gamma comparison figure, on a synthetic sweep folder."""

import numpy as np

from experiments.reports import report
from experiments.engine.folder import metrics_csv, run_csv_name


def _folder(tmp_path, blocks):
    """A sweep folder's groups and CSVs: blocks = {(algo, mdp, c1): [gammas]}."""
    groups, rows = [], []
    for (algo, mdp, c1), gammas in blocks.items():
        for g in gammas:
            name = f"{algo}_mdp{mdp}_c{c1}_gamma{g}"
            runs = tmp_path / "groups" / name / "runs"
            runs.mkdir(parents=True)
            steps = np.tile(np.arange(1, 6) * 10_000, (2, 1))
            metrics = {"env_steps": steps, "return": steps / 1e4 * g, "x_T": 0.1 + steps / 1e5, "l1_T": 100 / steps * 1e4}
            for seed in (0, 1):
                (runs / run_csv_name(g, seed)).write_text(metrics_csv(metrics, seed))
            groups.append({"name": name, "rows": [[g, 0], [g, 1]]})
            rows.append({"algo": algo, "mdp": mdp, "c1": c1, "c2": 1.0, "gamma": g, "group": name, "seeds": 2})
    return {"groups": groups}, rows


def test_one_figure_per_block_with_the_algorithms_that_have_two_gammas(tmp_path):
    cfg, rows = _folder(tmp_path, {("sac", 2, 1.0): [0.7, 0.8, 0.9], ("ppo", 2, 1.0): [0.7],
                                   ("trpo", 1, 1.0): [0.7, 0.9], ("sac", 1, 0.1): [0.7]})
    paths = report.plot_gamma_curves(str(tmp_path), cfg, rows)
    # MDP-2: SAC only (PPO has one gamma); MDP-1 at c = (1, 1): TRPO; MDP-1 at c = (0.1, 1): none
    assert sorted(p.rsplit("/", 1)[1] for p in paths) == ["gamma_mdp1_c1-1.png", "gamma_mdp2_c1-1.png"]
    for p in paths:
        assert open(p, "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    assert report.plot_gamma_curves(str(tmp_path), cfg, [r for r in rows if r["gamma"] == 0.7]) == []
    # a variant axis is not a gamma comparison
    assert report.plot_gamma_curves(str(tmp_path), cfg, [{**r, "variant": "v"} for r in rows]) == []
