"""Studies over many runs: sweeps, comparisons, optimization, executors, the paper's
experiment, the numerics study and the PI baseline's report.
"""
