"""The lite backend's crop model: training set from simulator renders, and its training."""
