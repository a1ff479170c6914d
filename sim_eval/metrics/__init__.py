"""Grasp metrics: Q1, penetration, diversity."""
