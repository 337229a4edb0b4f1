"""Suction physics: cup model, candidate sampling, collision, seal and dynamics checks."""
