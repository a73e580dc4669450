"""The laboratory around the ground station: the paper's scenarios and trajectories, the
in-process runner, starting the SITL processes and flying a scenario through the client.

The only part of ``gcs`` that may import the autopilot and the simulator (import-linter
contracts in pyproject.toml)."""
