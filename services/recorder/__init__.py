"""The recorder service: everything under the root into MCAP (see service.py)."""
