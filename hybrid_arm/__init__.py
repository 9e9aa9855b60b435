"""hybrid_arm: the Python library of the hybrid-arm stack for other hosts (`hybrid_arm.client`)."""
