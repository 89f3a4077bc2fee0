"""Baselines of the paper's Table I (constant velocity here; learned ones with the models)."""
