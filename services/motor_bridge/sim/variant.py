"""What makes one simulated drive unlike another: identity, units, power-up PDOs, quirks.

Every simulated drive is the same standard CiA 402 drive; a `DriveVariant` only changes its
power-up values and a few documented behaviours, so the bridge can be tested against drives
configured unlike ours without a second simulator. Selected per axis in the bridge TOML:

    [sim.axes.joint1.drive]
    preset = "ace"                 # optional: a named set of the fields below
    vendor_id = 0xACE
    product_code = 0x402402
    name = "ACE Servo 402"          # 0x1008
    units = "factor_group"          # "counts" (default) | "factor_group"
    pdo34_valid = true              # RPDO3/4 and TPDO3/4 valid at power-up
    mode_switch_lag_ms = 60         # 0x6061 follows 0x6060 this late
    quick_stop_option = 6           # 0x605A at power-up
    reboot_on_request = true        # object 0x2001: write "boot" and the drive power-cycles
    homing_methods = [17, 18, 37]   # what 0x6098 accepts; anything else is an SDO abort

Bad values are a ConfigError naming `sim.axes.<axis>.drive.<field>`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

from common.config import JOINT_NAMES, PRISMATIC, load_overlaid_toml
from common.errors import ConfigError

# This project's simulated drive (not a registered vendor id). The bridge must not assume it.
VENDOR_ID = 0x0000_05E1
PRODUCT_CODE = 0x0000_0402
REVISION = 0x0001_0000
DEVICE_NAME = "hybrid-arm sim drive"
HARDWARE_VERSION = "sim"
SOFTWARE_VERSION = "1.1"

UNITS = ("counts", "factor_group")
ALL_HOMING_METHODS = (17, 18, 35, 37)
QUICK_STOP_OPTIONS = range(0, 9)
ENCODER_COUNTS_PER_REV = 16384  # the simulated motors' encoders

# 0x60A8/0x60A9 (CiA 402 SI unit objects): prefix << 24 | unit << 16 | denominator << 8.
SI_METRE, SI_SECOND, SI_DEGREE, SI_INCREMENT = 0x01, 0x03, 0x41, 0xB5


def si_unit(prefix: int, unit: int, denominator: int = 0) -> int:
    return (prefix & 0xFF) << 24 | unit << 16 | denominator << 8


@dataclass(frozen=True)
class DriveVariant:
    vendor_id: int = VENDOR_ID
    product_code: int = PRODUCT_CODE
    revision: int = REVISION
    name: str = DEVICE_NAME
    units: str = "counts"
    pdo34_valid: bool = False
    mode_switch_lag_ms: float = 0.0
    quick_stop_option: int = 2
    reboot_on_request: bool = False
    homing_methods: tuple[int, ...] = ALL_HOMING_METHODS

    @property
    def mode_switch_lag_s(self) -> float:
        return self.mode_switch_lag_ms / 1000.0


STANDARD = DriveVariant()
#: The drive of issue 12's test: someone else's drive, configured unlike ours.
PRESETS = {
    "standard": {},
    "ace": dict(
        vendor_id=0xACE,
        product_code=0x402402,
        revision=0x0002_0003,
        name="ACE Servo 402",
        units="factor_group",
        pdo34_valid=True,
        mode_switch_lag_ms=60.0,
        quick_stop_option=6,
    ),
}


@dataclass(frozen=True)
class FactorGroup:
    """0x608F position encoder resolution, 0x6091 gear ratio, 0x6092 feed constant, each a pair
    (numerator, denominator); and the SI unit codes 0x60A8/0x60A9 they stand for."""

    encoder: tuple[int, int]  # increments, motor revolutions
    gear: tuple[int, int]  # motor revolutions, shaft revolutions
    feed: tuple[int, int]  # feed (user units), shaft revolutions
    si_position: int
    si_velocity: int

    @property
    def increments_per_user_unit(self) -> float:
        (inc, revs), (motor, shaft), (feed, feed_revs) = self.encoder, self.gear, self.feed
        return inc / revs * motor / shaft / (feed / feed_revs)


def factor_group(variant: DriveVariant, name: str, counts_per_unit: float) -> FactorGroup:
    """The power-up factor group: raw increments, or micrometres / millidegrees."""
    if variant.units == "counts":
        return FactorGroup(
            (1, 1), (1, 1), (1, 1), si_unit(0, SI_INCREMENT), si_unit(0, SI_INCREMENT, SI_SECOND)
        )
    motor_revs_per_unit = counts_per_unit / ENCODER_COUNTS_PER_REV
    if name in PRISMATIC:  # user unit 1 um; the "shaft" is the pulley, gear 1:1
        feed = round(1e6 / motor_revs_per_unit)
        return FactorGroup(
            (ENCODER_COUNTS_PER_REV, 1),
            (1, 1),
            (feed, 1),
            si_unit(-6, SI_METRE),
            si_unit(-6, SI_METRE, SI_SECOND),
        )
    gear = Fraction(motor_revs_per_unit * 2 * math.pi).limit_denominator(
        1000
    )  # motor revs per joint rev
    return FactorGroup(
        (ENCODER_COUNTS_PER_REV, 1),
        (gear.numerator, gear.denominator),
        (360_000, 1),
        si_unit(-3, SI_DEGREE),
        si_unit(-3, SI_DEGREE, SI_SECOND),
    )


# ------------------------------------------------------------------ configuration
def _field(where: str, key: str, value, kind):
    ok = isinstance(value, kind) and not (kind is not bool and isinstance(value, bool))
    if not ok:
        raise ConfigError(
            f"{where}.{key}", f"expected {getattr(kind, '__name__', kind)}, got {value!r}"
        )
    return value


def variant_from_dict(table: dict, where: str) -> DriveVariant:
    """A `[sim.axes.<axis>.drive]` table; unknown keys are refused (a typo is not a default)."""
    if not isinstance(table, dict):
        raise ConfigError(where, f"expected a table, got {table!r}")
    fields = {f.name: f for f in dataclasses.fields(DriveVariant)}
    values = dict(PRESETS.get(_preset(table, where), {}))
    for key, value in table.items():
        if key == "preset":
            continue
        if key not in fields:
            raise ConfigError(
                f"{where}.{key}", f"unknown; expected one of preset, {', '.join(fields)}"
            )
        values[key] = _check(where, key, value)
    return DriveVariant(**values)


def _preset(table: dict, where: str) -> str:
    preset = table.get("preset", "standard")
    if preset not in PRESETS:
        raise ConfigError(
            f"{where}.preset", f"expected one of {', '.join(PRESETS)}, got {preset!r}"
        )
    return preset


def _check(where: str, key: str, value):
    if key in ("vendor_id", "product_code", "revision"):
        value = _field(where, key, value, int)
        if not 0 <= value <= 0xFFFF_FFFF:
            raise ConfigError(f"{where}.{key}", f"expected 0..0xFFFFFFFF, got {value}")
        return value
    if key == "name":
        return _field(where, key, value, str)
    if key == "units":
        if value not in UNITS:
            raise ConfigError(
                f"{where}.units", f"expected one of {', '.join(UNITS)}, got {value!r}"
            )
        return value
    if key in ("pdo34_valid", "reboot_on_request"):
        return _field(where, key, value, bool)
    if key == "mode_switch_lag_ms":
        value = _field(where, key, value, (int, float))
        if not math.isfinite(value) or not 0 <= value <= 10_000:
            raise ConfigError(f"{where}.{key}", f"expected 0..10000 ms, got {value!r}")
        return float(value)
    if key == "quick_stop_option":
        if _field(where, key, value, int) not in QUICK_STOP_OPTIONS:
            raise ConfigError(f"{where}.{key}", f"expected 0..8, got {value}")
        return value
    methods = _field(where, key, value, list)  # homing_methods
    if not methods or any(m not in ALL_HOMING_METHODS or isinstance(m, bool) for m in methods):
        raise ConfigError(
            f"{where}.{key}", f"expected a non-empty list of {ALL_HOMING_METHODS}, got {value!r}"
        )
    return tuple(methods)


def variants_from_dict(data: dict) -> dict[str, DriveVariant]:
    """Every axis's variant from the bridge TOML's tables (the standard drive where none)."""
    axes = data.get("sim", {}).get("axes", {})
    return {
        name: variant_from_dict(axes[name]["drive"], f"sim.axes.{name}.drive")
        if isinstance(axes.get(name), dict) and "drive" in axes[name]
        else STANDARD
        for name in JOINT_NAMES
    }


def load_variants(path: str | Path | None = None) -> dict[str, DriveVariant]:
    """The variants in the packaged bridge.toml overlaid with `path`, as `load_bridge_config`."""
    return variants_from_dict(load_overlaid_toml("services.motor_bridge", "bridge.toml", path))
