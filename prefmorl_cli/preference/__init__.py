"""Preference learning: TPD comparisons, the trajectory buffer, and the weight learner W(s, a)."""
