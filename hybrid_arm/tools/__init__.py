"""Libraries behind armctl's commands.

Log replay, the Foxglove scene and exporter, log plots, certificates.

No argument parsing here (that is `armctl/`); each module is usable from a script or a test.
"""
