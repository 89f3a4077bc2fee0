"""Baselines of the paper's Table I: constant velocity (cv.py), VectorNet (vectornet.py) and FFW-ASP (ffw_asp.py)."""
