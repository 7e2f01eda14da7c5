"""The offline simulator (the paper's Section 4), no bus and no processes."""
