"""pwl_sim: simulator of lumped systems with symmetric piecewise-linear springs."""
