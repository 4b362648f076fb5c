"""Ensemble statistics: online moments whose memory does not grow with N, the barriers counted at
every step and their statistics, and result files."""
