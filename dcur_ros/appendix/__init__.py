"""The ideas of the paper's appendix: overlap diagnostic, time-predictor shaping, reordering, noisy rollouts."""
