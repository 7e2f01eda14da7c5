"""exo-motorsim: emulated CubeMars AK-series MIT-mode drivers and the leg they move."""
