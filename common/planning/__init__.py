"""The maths of planning: motion model, polyhedra, MIQCP formulation, solver adapter, planner, Monte Carlo (never imports zenoh or rerun)."""
