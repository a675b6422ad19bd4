"""Lock-step simulation of the whole fleet in one process, on simulated time."""
