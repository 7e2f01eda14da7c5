"""The processes: the fixed-rate loop, shared memory, the daemon and its interface."""
