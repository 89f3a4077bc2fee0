"""Lanelet2 maps: the hardened OSM reader, lanelets and boundaries, centrelines, map vectors."""
