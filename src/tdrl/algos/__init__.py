"""The algorithms: one module each, whose update reads like the paper's pseudo-code."""
