"""Running experiments: the run engine, its interlocks, operators and per-step results."""
