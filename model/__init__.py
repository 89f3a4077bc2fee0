"""Torch models (StarNet, joint-StarNet, baselines), their data loading, training and metrics.

May import ``pipeline`` (config, store schema, kinematics reference); never the other way round.
"""
