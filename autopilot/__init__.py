"""The autopilot: state estimation, control, the wind estimator and the x/y observer."""
