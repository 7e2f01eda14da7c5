"""The CAN side: the MIT-mode codec, the DBC, the bus and the motor channels."""
