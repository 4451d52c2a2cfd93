"""Across-seed statistics, the compare report and the figures, all read from stored runs."""
