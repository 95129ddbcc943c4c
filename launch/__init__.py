"""Sweep launching: `python -m launch.sweep` (Slurm job arrays or local processes) and `python -m launch.status`."""
