rerun: true                 # record explanations and metrics to <run_dir>/ebnn.rrd
explanation_every: 1        # record every k-th episode's explanation (thin for long sweeps)
