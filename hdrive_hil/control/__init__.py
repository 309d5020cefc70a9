"""Control: trajectories, axis controllers and filters, coupling strategies (no bus here)."""
