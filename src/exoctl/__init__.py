"""exoctl: sensorless admittance control (SHESO + ASMC) of a hip-knee exoskeleton."""

__version__ = "0.1.0"
