"""One control cycle, free of I/O: safety checks, the pipeline, the control core."""
