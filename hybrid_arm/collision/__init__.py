"""Obstacles and collision checking (issue 16): the world model, the arm's capsule geometry,
exact signed distances vectorized over configurations, and a path checker. Pure: no I/O
except `world.load_world_file`, which reads a TOML file."""
