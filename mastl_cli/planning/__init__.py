"""Planners: waypoints for every agent from a checked spec (learned: planner, train_planner;
MILP baseline: milp; evaluation cells: evaluate)."""
