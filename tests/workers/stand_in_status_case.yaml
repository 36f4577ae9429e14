# The stand-in LES reports its progress at once, then runs for a few seconds.
sleep: 3.0
status: {phase: averaging, t: 900.0, t_end: 2700.0, fraction: 0.333, eta_s: 1200.0, blocks: 2, worst_gain_se_relative: 0.004, target_se: 0.0025, ignored: "x"}
