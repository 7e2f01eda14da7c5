"""Reaching the daemon: the Zenoh link, certificates for remote operation."""
