"""Monte Carlo campaigns: many flights with their model error, wind and initial state drawn at
random, flown as one batch (``batch``), and their results as distributions."""
