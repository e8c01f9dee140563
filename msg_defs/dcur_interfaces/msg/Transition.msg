# One environment step (s_i, a_i, r_i, s_{i+1}) of a producer's history.
# index counts every transition the producer has made, from 0, without gaps:
# index i is the i-th environment step of the run.
uint64 index
# Episode number (from 0) and step within that episode (from 0).
uint32 episode
uint32 step
float64[] observation
float64[] action
float64 reward
float64[] next_observation
# terminated: the MDP reached a terminal state (no bootstrap).
# truncated: the episode was cut by a time limit (bootstrap from next_observation).
bool terminated
bool truncated
