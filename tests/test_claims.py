"""experiments/reports/claims.py: the paper's qualitative claims read off summary rows."""

import numpy as np

from experiments.reports import claims
from experiments.reports.report import _steps_to


def _row(algo, gamma, mdp=1, **metrics):
    return {"algo": algo, "gamma": gamma, "mdp": mdp, "c1": 1.0, "c2": 1.0, "group": f"{algo}_{gamma}",
            "group_runs": 5, "steps": 700_416, "wall_s": 1000.0, "machine": {"cpu_count": 2, "backend": "cpu"},
            **{k if k.endswith("_iqr") else f"{k}_median": v for k, v in metrics.items()}}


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


def test_smaller_gamma_lead_inside_the_seeds_scatter_is_no_clear_difference():
    close = [_row("sac", 0.7, l1_T=3.60, l1_T_iqr=0.27), _row("sac", 0.8, l1_T=3.58, l1_T_iqr=0.29)]
    (line,) = claims.gamma_lines(close)
    assert "**no**, best at γ 0.8; ahead of γ 0.7 by 0.02, within the seeds' IQR of 0.29: **no clear difference**" in line
    far = [_row("trpo", 0.7, l1_T=3.4, l1_T_iqr=0.14), _row("trpo", 0.8, l1_T=5.3, l1_T_iqr=0.5),
           _row("trpo", 0.9, l1_T=9.0, l1_T_iqr=0.3)]
    (line,) = claims.gamma_lines(far)
    assert "at every step down in γ; ahead of γ 0.8 by 1.9, more than the seeds' IQR of 0.5" in line
    assert "no clear difference" not in line
    mdp2 = [_row("ppo", 0.7, mdp=2, x_T=0.85, x_T_iqr=0.03), _row("ppo", 0.8, mdp=2, x_T=0.80, x_T_iqr=0.01)]
    assert "ahead of γ 0.8 by 0.05, more than the seeds' IQR of 0.03" in claims.gamma_lines(mdp2)[0]


def test_ppo_discrepancy_needs_close_returns_and_far_losses():
    seen = [_row("ppo", 0.7, l1_T=30.0, **{"return": 47.0}), _row("trpo", 0.7, l1_T=6.0, **{"return": 49.0})]
    (line,) = claims.ppo_discrepancy_lines(seen)
    assert "(5x)" in line and "**reproduced**" in line and "paper: return 46.93 vs 48.88, L1_T 4.9x" in line
    gone = [_row("ppo", 0.8, l1_T=7.0, **{"return": 48.0}), _row("trpo", 0.8, l1_T=6.0, **{"return": 48.5})]
    assert "**not reproduced**" in claims.ppo_discrepancy_lines(gone)[0]
    assert "not checkable" in claims.ppo_discrepancy_lines(seen[:1])[0]
    # an MDP-1 claim: in the report only where the folder's grid has MDP-1
    heading = "PPO's return looks fine while its terminal loss does not (MDP-1, c = (1, 1)):"
    assert heading in claims.claims_markdown(seen, {"spec": {"mdps": [1]}}, {})
    assert heading not in claims.claims_markdown(seen, {"spec": {"mdps": [2]}}, {})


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


def _written(c1, l1, algo="sac", gamma=0.7):
    return {**_row(algo, gamma, l1_T=l1), "c1": c1, "group": f"{algo}_{gamma}_c{c1}"}


def test_written_reward_against_c11_on_terminal_metrics():
    cfg = {"spec": {"mdps": [1], "coefs": [[1.0, 1.0]], "extra": [{"algos": ["sac"], "coefs": [[0.1, 1.0]]}]}}
    assert claims._written_in_grid(cfg)
    assert not claims._written_in_grid({"spec": {"mdps": [1], "coefs": [[1.0, 1.0]], "extra": None}})
    assert not claims._written_in_grid({"spec": {"mdps": [2], "coefs": [[0.1, 1.0]]}})  # MDP-1's reward only
    rows = [_row("sac", 0.7, l1_T=4.0), _written(0.1, 6.0), _written(0.0, 3.0)]
    lines = claims.written_reward_lines(rows)
    assert len(lines) == 2 and "c = (0.1, 1)" in lines[0] and "c = (0, 1)" in lines[1]  # as written, in order
    assert "1.50x, **higher (worse)**" in lines[0] and "0.75x, **lower (better)**" in lines[1]
    assert "not finished yet" in claims.written_reward_lines([_written(0.1, 6.0)])[0]
    noisy = [{**rows[0], "l1_T_iqr": 0.3}, {**_written(0.1, 3.8), "l1_T_iqr": 1.2}]  # 0.2 apart, IQR 1.2
    assert "0.95x, **no clear difference (within the seeds' IQR of 1.2)**" in claims.written_reward_lines(noisy)[0]
    assert "not checkable yet" in claims.written_reward_lines(rows[:1])[0]
    (md,) = [m for m in claims.claims_markdown(rows, cfg, {}) if m.startswith("The reward as the paper writes")]
    assert not any(m.startswith("The reward as") for m in claims.claims_markdown(rows, {"spec": {}}, {}))


def test_goals_sac_l1_and_best_gamma_rows_against_the_papers_best():
    cfg = {"spec": {"gammas": [0.7, 0.8, 0.9]}}
    rows = [_row("sac", 0.7, l1_T=3.4), _row("ppo", 0.8, l1_T=12.0), _row("ppo", 0.9, l1_T=11.0),
            _row("trpo", 0.7, l1_T=5.0), _row("trpo", 0.8, l1_T=7.0), _row("trpo", 0.9, l1_T=8.0),
            _row("sac", 0.7, mdp=2, x_T=0.85), _written(0.1, 1.0)]  # a written-c row is not a goal row
    text = {line.split(":")[0]: line for line in claims.goal_lines(rows, cfg)}
    assert "3.4, **met**" in text["- MDP-1 SAC γ 0.7 L1_T <= 3.5 (model L1* = 3.224, paper 6.014)"]
    # PPO's best 11 (gamma 0.9) against the paper's best 11.85 (gamma 0.8): better, though only two gammas in
    assert "L1_T 11 (γ 0.9, of γ 0.8, 0.9 finished so far) against the paper's best 11.85 (γ 0.8): **better**" \
        in text["- MDP-1 PPO"]
    assert "(γ 0.7, of γ 0.7, 0.8, 0.9) against the paper's best 6.147 (γ 0.7): **better**" in text["- MDP-1 TRPO"]
    assert "x_T 0.85" in text["- MDP-2 SAC"] and "0.8559" in text["- MDP-2 SAC"] and "**not better**" in text["- MDP-2 SAC"]
    assert "L1_T 1 (" not in " ".join(text.values())  # the written-c row (L1_T 1) is no best row
    missed = claims.goal_lines([_row("sac", 0.7, l1_T=3.6)], cfg)
    assert "3.6, **not met**" in missed[0] and "L1_T 3.6 (γ 0.7, of γ 0.7 finished so far)" in missed[1]
    assert "not checkable yet" in claims.goal_lines([_row("ppo", 0.7, l1_T=3.6)], cfg)[0]


def test_wall_time_one_line_per_machine():
    cfg = {"environment": {"cpu_count": 2, "backend": "cpu"}}
    gpu = {"backend": "gpu", "device_kind": "NVIDIA H100 80GB HBM3", "local_devices": 1, "processes": 1}
    rows = [_row("sac", 0.7, l1_T=3.0), {**_row("ppo", 0.8, l1_T=3.0), "wall_s": 100.0, "machine": gpu},
            {**_row("trpo", 0.8, l1_T=3.0), "wall_s": 50.0, "machine": gpu}]
    lines = claims.wall_lines(rows, cfg)
    assert len(lines) == 2
    assert "1 groups, 5 runs" in lines[0] and "(2-CPU cpu machine)" in lines[0] and "200-200 s" in lines[0]
    assert "2 groups, 10 runs" in lines[1] and "(NVIDIA H100 80GB HBM3)" in lines[1] and "10-20 s" in lines[1]
    assert claims.machine_label({**gpu, "local_devices": 4}) == "4 x NVIDIA H100 80GB HBM3"
    assert claims.machine_label({"backend": "cpu", "cpu_count": 16}) == "16-CPU cpu machine"
