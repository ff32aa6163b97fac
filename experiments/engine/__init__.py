"""The sweep engine: what every study runs on.

A *spec* (``spec`` / ``presets``: a named grid resolved with command-line
overrides) expands into *groups* (``groups``: one jitted program each, seeds
x gammas in one batch). ``sweep`` trains them into one results folder that
``folder`` lays out (config.json, groups/<name>/{group.json, runs/*.csv,
ckpt/, done.json}, summary.json, sweep.lock), ``summary`` tabulates, ``merge``
joins across folders; ``live_log`` and ``multiprocess`` serve long and
multi-process runs. The engine imports the library and nothing of
``experiments.studies``.
"""
