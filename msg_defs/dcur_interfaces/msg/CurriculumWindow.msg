# The eligible teacher indices [low, high) at student gradient step `step`.
# released: every index below it has been published on the data topic.
uint64 step
uint64 low
uint64 high
uint64 released
uint64 total
string curriculum
