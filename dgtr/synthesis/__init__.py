"""Grasp synthesis: DexGraspNet energy and annealed optimiser."""
