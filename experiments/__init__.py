"""The study code of the repository (not installed with the wheel).

    engine/   the sweep: specs and presets, groups, the results folder, summary, merge, logs, processes
    reports/  a sweep folder's report: tables, the paper's claims, figures
    studies/  robust control, drift control, black-box baselines, bad starts, the x*(xi) table
    tools/    benchmarks, the notebook runner, the multi-host demo, shell recipes for long grids

The commands keep short names: ``python -m experiments.sweep`` (also
``report``, ``merge``, ``robust``, ``drift``, ``baselines``, ``optimum_table``,
``bench``) each run the ``main`` of the module they name in their docstring.
Layering: studies -> reports -> engine -> temporl_jax; nothing imports upwards.
"""
