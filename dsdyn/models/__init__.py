"""Networks only: encoders, the flow-matching planner. No file I/O, no environment code."""
