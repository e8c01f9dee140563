"""Results of runs: the run log (progress.csv, config.json), metrics (M1, M2, SE), reports, checkpoints."""
