# Many consecutive transitions in one message, for bulk transfer.
# The batch holds indices [first_index, first_index + count), in order.
# Array fields are flat and row-major: observations has count * observation_dim
# values, actions has count * action_dim values.
uint64 first_index
uint32 count
uint32 observation_dim
uint32 action_dim
uint32[] episode
uint32[] step
float64[] observations
float64[] actions
float64[] rewards
float64[] next_observations
bool[] terminated
bool[] truncated
