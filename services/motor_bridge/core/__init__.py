"""The bridge's pure core: data types, drive lifecycle, setpoint follower, guards, PID, stats.
No bus, no clock, no network; nothing here imports can or canopen."""
