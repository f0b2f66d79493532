"""What runs leave behind: the plan file, run records, Rerun rendering and plots."""
