"""Reports: a sweep folder's (tables beside the paper's, its claims checked with numbers) and
each study's (robust, baselines, drift), all drawing through ``figures``, the one plot helper."""
