# One finished episode of a producer's history.
uint32 episode
float64 episode_return
uint32 length
# The episode's transitions are indices [first_index, end_index).
uint64 first_index
uint64 end_index
bool terminated
bool truncated
# Seconds since the producer started.
float64 wall_time
