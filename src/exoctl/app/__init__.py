"""What people run: the operator's CLI, the demo, reports and figures."""
