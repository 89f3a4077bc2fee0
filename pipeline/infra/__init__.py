"""Shared machinery of every stage: atomic files, partitions, locks, workers, progress, ownership."""
