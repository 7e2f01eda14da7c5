"""What the tests stand on, by job: the bus, the processes, a CAN instrument, the notify socket,
the host check, the rig."""
