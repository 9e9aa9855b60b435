"""The world service (issue 16): arm/world and arm/world/state."""
