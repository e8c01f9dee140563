# Deterministic test episodes run after a training epoch.
uint32 epoch
uint64 env_steps
uint64 gradient_steps
float64[] episode_returns
uint32[] episode_lengths
float64 mean_return
float64 std_return
float64 min_return
float64 max_return
float64 mean_length
# Seconds since training started.
float64 wall_time
