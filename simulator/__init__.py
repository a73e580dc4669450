"""The simulator: 6-DOF plant, rotors, aerodynamics, ground contact and sensor models."""
