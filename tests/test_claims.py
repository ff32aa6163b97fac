"""experiments/claims.py: the paper's qualitative claims read off summary rows."""

import numpy as np

from experiments import claims
from experiments.report import _steps_to


def _row(algo, gamma, mdp=1, **metrics):
    return {"algo": algo, "gamma": gamma, "mdp": mdp, "c1": 1.0, "c2": 1.0, "group": f"{algo}_{gamma}",
            "group_runs": 5, "steps": 700_416, "wall_s": 1000.0, **{f"{k}_median": v for k, v in metrics.items()}}


def test_smaller_gamma_verdicts():
    rows = [_row("sac", 0.7, l1_T=3.4), _row("sac", 0.8, l1_T=4.0), _row("sac", 0.9, l1_T=9.0),
            _row("ppo", 0.7, l1_T=12.0), _row("ppo", 0.8, l1_T=8.0), _row("ppo", 0.9, l1_T=20.0),
            _row("trpo", 0.7, l1_T=5.0), _row("trpo", 0.8, l1_T=6.0), _row("trpo", 0.9, l1_T=5.5),
            _row("sac", 0.7, mdp=2, x_T=0.86), _row("sac", 0.9, mdp=2, x_T=0.87)]
    lines = claims.gamma_lines(rows)
    text = {line.split(":")[0]: line for line in lines}
    assert "**yes**, at every step down" in text["- MDP-1, c = (1, 1), SAC"]
    assert "**no**, best at γ 0.8" in text["- MDP-1, c = (1, 1), PPO"]
    assert "the paper's best: γ 0.8" in text["- MDP-1, c = (1, 1), PPO"]  # paper: 30.01, 11.85, 23.30
    assert "**yes** for the best (γ 0.7), not at every step" in text["- MDP-1, c = (1, 1), TRPO"]
    assert "**no**, best at γ 0.9" in text["- MDP-2, c = (1, 1), SAC"]  # x_T: higher is better
    assert claims.gamma_lines([_row("sac", 0.7, l1_T=3.0)])[0].endswith("(no algorithm has two finished gammas)")


def test_ppo_discrepancy_needs_close_returns_and_far_losses():
    seen = [_row("ppo", 0.7, l1_T=30.0, **{"return": 47.0}), _row("trpo", 0.7, l1_T=6.0, **{"return": 49.0})]
    (line,) = claims.ppo_discrepancy_lines(seen)
    assert "(5x)" in line and "**reproduced**" in line and "paper: return 46.93 vs 48.88, L1_T 4.9x" in line
    gone = [_row("ppo", 0.8, l1_T=7.0, **{"return": 48.0}), _row("trpo", 0.8, l1_T=6.0, **{"return": 48.5})]
    assert "**not reproduced**" in claims.ppo_discrepancy_lines(gone)[0]
    assert "not checkable" in claims.ppo_discrepancy_lines(seen[:1])[0]


def test_steps_to_quasi_tl_counts_actions_and_never():
    x = np.array([[0.1, 0.1, 0.1], [0.5, 0.9, 0.1], [0.9, 0.9, 0.2], [0.9, 0.9, 0.3]])  # (steps, episodes)
    assert _steps_to(x, 0.85) == {"median": 2.0, "reached": 2, "episodes": 3}
    assert _steps_to(x, 0.95) == {"median": None, "reached": 0, "episodes": 3}
    entry = {"group": "sac_g", "gamma": 0.7, "seed": 2, "x_star": 0.87,
             "steps_to_quasi_tl": {"rho0": _steps_to(x, 0.85), "ood": {"median": 12.0, "reached": 3, "episodes": 3}}}
    (line,) = claims.quasi_tl_lines({2: entry})
    assert "2 from ρ_0 (reached in 2/3 episodes)" in line and "12 from Σ_test" in line and "**no**" in line
    entry["steps_to_quasi_tl"]["ood"]["median"] = 9.0
    assert "**yes**" in claims.quasi_tl_lines({2: entry})[0]


def test_wall_time_against_three_hours():
    (line,) = claims.wall_lines([_row("sac", 0.7, l1_T=3.0), _row("ppo", 0.7, l1_T=3.0)], {"environment": {
        "cpu_count": 2, "backend": "cpu"}})
    assert "2 groups, 10 runs" in line and "0.56 h" in line and "200-200 s" in line and "54.0-54.0x" in line
