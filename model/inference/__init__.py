"""Trained runs at work: prediction, evaluation and metrics, `starnet predict`, export, pictures."""
