"""The aircraft and its physics: frames, the accelerometer model, multi-blade
coordinates, the aircraft configuration and the laser calibration (docs/physics.md)."""
