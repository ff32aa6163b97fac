"""Tools: benchmarks, the notebook runner, the multi-host demo and the shell
recipes that chain studies (CPU and lent-GPU grids)."""
