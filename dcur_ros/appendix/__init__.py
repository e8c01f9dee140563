"""The paper's appendix ideas: overlap diagnostic, time-predictor shaping, reordering, noisy rollouts."""
