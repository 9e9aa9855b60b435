"""A homing run (arm/cmd/home), one axis at a time: CiA 402 homing mode, the start edge, the
outcome from the statusword, then back to CSP/CSV. Every SDO (the mode switches) is carried
out by the cycle thread on request (ControlLoop.switch_mode); this only asks and waits.
"""

from __future__ import annotations

from common.errors import MessageError
from services.motor_bridge.io.loop import ControlLoop
from services.motor_bridge.io.startup import StartupError
from services.motor_bridge.protocol import cia402

HOMING_TIMEOUT_S = 30.0
HOMING_ORDER = ("slider1", "slider2", "joint1", "joint2", "joint3", "joint4")
MODE_SWITCH_TIMEOUT_S = 1.0  # 0x6061 must show a new 0x6060 within this


def home_axes(loop: ControlLoop, model, axes: list[str] | None) -> list[str]:
    """Home `axes` (default all, in HOMING_ORDER); returns the names homed. A carriage is homed
    only if its home position keeps the carriage constraints with the other carriage where it is."""
    names = [a.name for a in loop.axes]
    wanted = list(HOMING_ORDER) if axes is None else list(axes)
    if not all(n in names for n in wanted):
        raise MessageError("axes", f"expected a list of axis names from {', '.join(names)}")
    homed = []
    for name in wanted:
        _home_one(loop, model, names.index(name))
        homed.append(name)
    return homed


def _check_spacing(loop: ControlLoop, model, i: int) -> None:
    axis = loop.axes[i]
    if axis.name not in ("slider1", "slider2"):
        return
    other = loop.status.measured[1 - i]
    spacing = other - axis.home_position if i == 0 else axis.home_position - other
    if not model.min_carriage_spacing_m <= spacing <= model.max_carriage_spacing_m:
        raise MessageError(
            "axes",
            f"homing {axis.name} to {axis.home_position:g} m would make the carriage "
            f"spacing {spacing:.3f} m (allowed {model.min_carriage_spacing_m:g}.."
            f"{model.max_carriage_spacing_m:.3f} m); move the other carriage first",
        )


def _home_one(loop: ControlLoop, model, i: int) -> None:
    name = loop.axes[i].name
    run_mode = cia402.Mode.CSV if loop.axes[i].mode == "csv" else cia402.Mode.CSP
    _check_spacing(loop, model, i)
    status = loop.status
    if not status.all_enabled or status.fault is not None:
        raise MessageError(
            "request", "homing needs every drive OPERATION ENABLED and no latched fault"
        )
    # The mode first: the drive starts homing on the rising edge of controlword bit 4,
    # which the controller sends one cycle after the request.
    _switch(loop, i, cia402.Mode.HOMING)
    try:
        loop.request(f"home:{i}")
    except RuntimeError as exc:
        _switch(loop, i, run_mode)
        raise MessageError("request", str(exc)) from None
    try:
        if not loop.wait_for(
            lambda s: s.homed is not None or s.fault is not None or s.homing_axis != i,
            HOMING_TIMEOUT_S,
        ):
            raise MessageError(
                "axes", f"{name}: homing did not finish within {HOMING_TIMEOUT_S:g} s"
            )
        status = loop.status
        if status.homing_axis != i:
            raise MessageError("axes", f"{name}: homing interrupted (a stop, disable or reset)")
        if status.homed is not True:
            raise MessageError(
                "axes",
                f"{name}: homing failed ({loop.homing_report(i)}; "
                f"fault {status.fault.code if status.fault else 'none'})",
            )
    finally:
        try:
            _switch(loop, i, run_mode)
        finally:
            loop.request("home_done")


def _switch(loop: ControlLoop, i: int, mode) -> None:
    """A mode switch that waits for 0x6061; a drive that does not follow is named."""
    try:
        loop.switch_mode(i, mode, MODE_SWITCH_TIMEOUT_S)
    except StartupError as exc:
        raise MessageError("axes", str(exc)) from None
