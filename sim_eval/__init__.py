"""Physics validation (MuJoCo) and grasp metrics."""
