"""The arm's kinematics as a library: FK, closed-form IK, the rail family, Jacobians, workspace.

Pure (numpy only, no I/O). Used by the kinematics service, the trajectory service, armctl and
the benchmarks; the service that answers `arm/ik` lives in `services/kinematics/`.
"""
