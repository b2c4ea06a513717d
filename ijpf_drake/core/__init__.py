"""Pure-NumPy core of ijpf_drake: poses, resampling, priors, the particle filter
and the baseline estimators. Nothing here imports Drake."""
