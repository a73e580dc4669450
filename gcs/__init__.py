"""The ground station: trajectories, in-process reproduction, SITL demo, telemetry logs."""
