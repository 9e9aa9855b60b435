"""The trajectory service: goals and teleop jogs in, jerk-limited setpoints on arm/cmd/joints
out (docs/trajectory.md). The pure core is `executor.py`; the Zenoh side is `service.py`."""
