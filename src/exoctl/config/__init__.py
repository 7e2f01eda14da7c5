"""Configuration: typed settings and their defaults, layering of files, live parameters."""
