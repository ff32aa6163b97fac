"""Studies: the paper grid's extras, the black-box baselines, robust control,
drift control, bad starts, the x*(xi) table. Each uses the engine and the
library only."""
