"""The simulated vehicle: encoders, tyre, road, drivetrain and body (pure, deterministic)."""
