"""The bridge's pure core: its data types, the drive lifecycle, the setpoint follower, guards, PID, stats.
No bus, no clock, no network; nothing here imports can or canopen."""
