"""The experiment store (run folders, tables, checkpoints, locks), the runner and sweeps."""
