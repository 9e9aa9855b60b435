"""python -m bench.gc_probe PAYLOAD: KinematicsHandlers.ik on a payload file, per GC setup.

Runs in a fresh process, so the heap looks like the service's. The garbage-collector setups a
service could use are timed round-robin (machine noise hits all alike): `default`, `freeze`
(gc.freeze() after start-up), `threshold` (gen-0 threshold 50k) and `off`. Prints the median
ms of each as JSON.
"""

from __future__ import annotations

import gc
import json
import sys
import time

import numpy as np

from common.config import load_arm_model
from services.kinematics.handlers import KinematicsHandlers

REPEATS = 9
MODES = ("default", "freeze", "threshold", "off")


def _set(mode: str) -> None:
    gc.collect()
    if mode == "freeze":
        gc.freeze()
    elif mode == "threshold":
        gc.set_threshold(50_000, 20, 20)
    elif mode == "off":
        gc.disable()


def _reset(defaults: tuple[int, int, int]) -> None:
    gc.enable()
    gc.unfreeze()
    gc.set_threshold(*defaults)


def main(path: str) -> None:
    handlers = KinematicsHandlers(load_arm_model())
    with open(path, "rb") as f:
        payload = f.read()
    defaults = gc.get_threshold()
    handlers.ik(payload)  # warm-up
    times: dict[str, list[float]] = {mode: [] for mode in MODES}
    for _ in range(REPEATS):
        for mode in MODES:
            _set(mode)
            t0 = time.perf_counter_ns()
            handlers.ik(payload)
            times[mode].append((time.perf_counter_ns() - t0) / 1e6)
            _reset(defaults)
    print(json.dumps({mode: float(np.median(t)) for mode, t in times.items()}))


if __name__ == "__main__":
    main(sys.argv[1])
