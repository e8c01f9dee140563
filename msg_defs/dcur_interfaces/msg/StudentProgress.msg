# A student announces the gradient step t it is about to take. A player answers
# with the curriculum window C(t) once every transition in it has been released.
uint64 step
