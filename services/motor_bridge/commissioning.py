"""What one drive must be told or shown at start-up, from `bridge.toml`: its expected identity,
the units it speaks, extra SDO writes from its manual (a factor group), the CiA 402 options
(0x605A, 0x6007, 0x60C2, homing method) and an optional EDS/DCF of the drive.

Pure parsing and checks (the EDS file is read once, at load). Every problem is a ConfigError
naming the axis and the field, so a bad file is refused before any drive is enabled.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

from common.errors import ConfigError

#: CiA 402 homing methods (0x6098): 1-14 and 17-30 switches and index pulses, 33-34 index pulse
#: only, 35 current position (older editions), 37 current position (editions that replace 35).
HOMING_METHODS = frozenset((*range(1, 15), *range(17, 31), 33, 34, 35, 37))
#: 0x605A: 0 disable drive function, 1-4 stop then SWITCH ON DISABLED, 5-8 stop and stay in
#: QUICK STOP ACTIVE.
QUICK_STOP_OPTIONS = range(0, 9)
#: 0x6007: 0 no action, 1 fault signal, 2 disable voltage, 3 quick stop.
ABORT_CONNECTION_OPTIONS = range(0, 4)

#: Position units the bridge converts: drive units per m (prismatic) or per rad (revolute).
#: "counts" are encoder increments: their scale comes from the axis' encoder and gearing.
POSITION_UNITS = {
    "prismatic": {"m": 1.0, "mm": 1e3, "um": 1e6, "0.1um": 1e7},
    "revolute": {
        "rad": 1.0,
        "mrad": 1e3,
        "urad": 1e6,
        "deg": 180 / math.pi,
        "0.01deg": 18000 / math.pi,
        "0.001deg": 180000 / math.pi,
    },
}
#: Velocity units: drive units per m/s or rad/s; "rpm" is the motor shaft's rev/min.
VELOCITY_UNITS = {
    "prismatic": {"m/s": 1.0, "mm/s": 1e3, "um/s": 1e6},
    "revolute": {
        "rad/s": 1.0,
        "mrad/s": 1e3,
        "deg/s": 180 / math.pi,
        "0.01deg/s": 18000 / math.pi,
        "0.001deg/s": 180000 / math.pi,
    },
}

#: CiA 303-2 / CiA 890 unit codes in 0x60A8 (position) and 0x60A9 (velocity): byte 3 prefix
#: (power of ten), byte 2 unit, byte 1 denominator (time), byte 0 reserved.
SI_UNIT_CODES = {0x01: "m", 0x10: "rad", 0x41: "deg", 0xB4: "rev", 0xB5: "inc"}
SI_TIME_CODES = {0x03: "s", 0x47: "min"}
_SI_OF = {
    "counts": ("inc", 0),
    "m": ("m", 0),
    "mm": ("m", -3),
    "um": ("m", -6),
    "0.1um": ("m", -7),
    "rad": ("rad", 0),
    "mrad": ("rad", -3),
    "urad": ("rad", -6),
    "deg": ("deg", 0),
    "0.01deg": ("deg", -2),
    "0.001deg": ("deg", -3),
}

SDO_TYPES = {"u8": "<B", "u16": "<H", "u32": "<I", "i8": "<b", "i16": "<h", "i32": "<i"}


@dataclass(frozen=True)
class SdoWrite:
    """One commissioning write from the drive's manual, read back after writing."""

    index: int
    subindex: int
    fmt: str  # struct format, "<I" ...
    value: int


@dataclass(frozen=True)
class DriveSettings:
    """The per-axis drive settings; defaults fit a drive that speaks encoder counts."""

    vendor_id: int | None = None
    product_code: int | None = None
    revision: int | None = None
    position_unit: str = "counts"
    velocity_unit: str = "counts/s"
    commissioning: tuple[SdoWrite, ...] = ()
    quick_stop_option: int = 2
    abort_connection_option: int = 3
    interpolation_period: bool = True  # write 0x60C2 = the cycle period
    eds: str | None = None
    object_names: dict = field(
        default_factory=dict, compare=False, hash=False
    )  # (index, sub) -> EDS name

    @property
    def expected_identity(self) -> dict[int, int]:
        """0x1018 subindex -> expected value, for those given."""
        return {
            sub: v
            for sub, v in ((1, self.vendor_id), (2, self.product_code), (3, self.revision))
            if v is not None
        }

    def si_position(self) -> tuple[str, int] | None:
        return _SI_OF.get(self.position_unit)


def _integer(value, where: str, lo: int, hi: int) -> int:
    """An int, or a string holding one ("0x5E1"): identities are often copied as hex text."""
    if isinstance(value, str):
        try:
            value = int(value.strip(), 0)
        except ValueError:
            raise ConfigError(where, f"expected a number, got {value!r}") from None
    if not isinstance(value, int) or isinstance(value, bool):
        raise ConfigError(where, f"expected a number, got {value!r}")
    if not lo <= value <= hi:
        raise ConfigError(where, f"expected {lo}..{hi:#x}, got {value:#x}")
    return value


def _choice(t: dict, key: str, where: str, allowed, default: int) -> int:
    if key not in t:
        return default
    v = _integer(t[key], f"{where}.{key}", -(1 << 31), (1 << 31) - 1)
    if v not in allowed:
        raise ConfigError(
            f"{where}.{key}", f"expected one of {', '.join(map(str, allowed))}, got {v}"
        )
    return v


def homing_method(t: dict, where: str, default: int = 37) -> int:
    v = _choice(t, "homing_method", where, sorted(HOMING_METHODS), default)
    return v


def _commissioning(items, where: str) -> tuple[SdoWrite, ...]:
    if not isinstance(items, list):
        raise ConfigError(where, "expected a list of [index, subindex, type, value]")
    out = []
    for k, item in enumerate(items):
        at = f"{where}[{k}]"
        if not isinstance(item, list) or len(item) != 4:
            raise ConfigError(at, f"expected [index, subindex, type, value], got {item!r}")
        index, sub = (
            _integer(item[0], f"{at}.index", 0x1000, 0xFFFF),
            _integer(item[1], f"{at}.subindex", 0, 0xFF),
        )
        if item[2] not in SDO_TYPES:
            raise ConfigError(
                f"{at}.type", f"expected one of {', '.join(SDO_TYPES)}, got {item[2]!r}"
            )
        bits = int(item[2][1:])
        signed = item[2][0] == "i"
        lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
        out.append(
            SdoWrite(index, sub, SDO_TYPES[item[2]], _integer(item[3], f"{at}.value", lo, hi))
        )
    return tuple(out)


def _unit(
    t: dict, key: str, where: str, table: dict, counts_name: str, extra: tuple[str, ...] = ()
) -> str:
    v = t.get(key, counts_name)
    allowed = (counts_name, *table, *extra)
    if v not in allowed:
        raise ConfigError(
            f"{where}.{key}", f"cannot convert {v!r}; expected one of {', '.join(allowed)}"
        )
    return v


def unit_scales(
    settings: DriveSettings, kind: str, counts_per_unit: float, counts_per_rev: int
) -> tuple[float, float]:
    """(drive position units per m or rad, drive velocity units per m/s or rad/s)."""
    p = (
        counts_per_unit
        if settings.position_unit == "counts"
        else POSITION_UNITS[kind][settings.position_unit]
    )
    if settings.velocity_unit == "counts/s":
        v = counts_per_unit
    elif settings.velocity_unit == "rpm":
        v = counts_per_unit / counts_per_rev * 60.0  # motor revolutions per minute
    else:
        v = VELOCITY_UNITS[kind][settings.velocity_unit]
    return p, v


def drive_settings(
    t: dict, where: str, prismatic: bool, eds_base: Path | None = None
) -> DriveSettings:
    kind = "prismatic" if prismatic else "revolute"
    ident = t.get("identity", {})
    if not isinstance(ident, dict):
        raise ConfigError(
            f"{where}.identity", "expected a table with vendor_id, product_code, revision"
        )
    ids = {
        k: _integer(ident[k], f"{where}.identity.{k}", 0, 0xFFFF_FFFF) if k in ident else None
        for k in ("vendor_id", "product_code", "revision")
    }
    interp = t.get("interpolation_period", True)
    if not isinstance(interp, bool):
        raise ConfigError(
            f"{where}.interpolation_period", f"expected true or false, got {interp!r}"
        )
    eds = t.get("eds")
    if eds is not None and not isinstance(eds, str):
        raise ConfigError(f"{where}.eds", f"expected a file name, got {eds!r}")
    return DriveSettings(
        **ids,
        position_unit=_unit(t, "position_unit", where, POSITION_UNITS[kind], "counts"),
        velocity_unit=_unit(t, "velocity_unit", where, VELOCITY_UNITS[kind], "counts/s", ("rpm",)),
        commissioning=_commissioning(t.get("commissioning", []), f"{where}.commissioning"),
        quick_stop_option=_choice(t, "quick_stop_option", where, QUICK_STOP_OPTIONS, 2),
        abort_connection_option=_choice(
            t, "abort_connection_option", where, ABORT_CONNECTION_OPTIONS, 3
        ),
        interpolation_period=interp,
        eds=_resolve(eds, eds_base) if eds else None,
    )


def _resolve(name: str, base: Path | None) -> str:
    path = Path(name)
    if not path.is_absolute() and not path.exists() and base is not None and (base / path).exists():
        path = base / path
    return str(path)


def interpolation_period(period_s: float) -> tuple[int, int]:
    """0x60C2 (sub 1 value U8, sub 2 exponent I8): whole milliseconds when exact (what most
    drives take), else the finest exponent whose value fits a byte (the nearest value)."""
    for exponent in (-3, -4, -5, -6):
        value = round(period_s / 10.0**exponent)
        if 1 <= value <= 255 and abs(value * 10.0**exponent - period_s) < 1e-9:
            return value, exponent
    for exponent in range(-6, 1):
        value = round(period_s / 10.0**exponent)
        if 1 <= value <= 255:
            return value, exponent
    raise ConfigError("cycle.rate_hz", f"a period of {period_s:g} s does not fit 0x60C2")


def decode_si_unit(code: int) -> tuple[str | None, int, str | None]:
    """0x60A8/0x60A9 -> (unit name or None when unknown, power of ten, time unit or None)."""
    prefix = (code >> 24) & 0xFF
    prefix = prefix - 256 if prefix >= 128 else prefix
    return SI_UNIT_CODES.get((code >> 16) & 0xFF), prefix, SI_TIME_CODES.get((code >> 8) & 0xFF)


def load_eds(
    settings: DriveSettings, node_id: int, where: str, needed: list[tuple[int, int, str]]
) -> DriveSettings:
    """Parse the axis' EDS/DCF; every (index, sub) in `needed` must exist. Returns the settings
    with the EDS's object names and, where the axis gives no identity, the EDS's vendor and
    product ([DeviceInfo]) as the expected identity: naming a drive's EDS names that drive."""
    import canopen  # only when an EDS is given

    try:
        od = canopen.import_od(settings.eds, node_id)
    except FileNotFoundError:
        raise ConfigError(f"{where}.eds", f"no such file: {settings.eds}") from None
    except Exception as exc:  # configparser, ValueError, KeyError: whatever the file breaks
        raise ConfigError(
            f"{where}.eds",
            f"{settings.eds} does not parse as an EDS/DCF: {type(exc).__name__}: {str(exc)[:200]}",
        ) from None
    names = {}
    for index, sub, what in needed:
        try:
            obj = od[index]
            var = obj if sub == 0 and not hasattr(obj, "subindices") else obj[sub]
        except KeyError:
            raise ConfigError(
                f"{where}.eds",
                f"{settings.eds} lacks 0x{index:04X}:{sub} ({what}), "
                f"which the bridge writes or reads at start-up",
            ) from None
        names[(index, sub)] = var.name
    info = od.device_information
    defaults = {}
    if not settings.expected_identity:
        defaults = {
            k: v
            for k, v in (("vendor_id", info.vendor_number), ("product_code", info.product_number))
            if v
        }
    return dataclasses.replace(settings, object_names=names, **defaults)


_EXPECTED_VELOCITY = {
    "counts/s": ("inc", 0, "s"),
    "0.01deg/s": ("deg", -2, "s"),
    "0.001deg/s": ("deg", -3, "s"),
    "m/s": ("m", 0, "s"),
    "mm/s": ("m", -3, "s"),
    "um/s": ("m", -6, "s"),
    "rad/s": ("rad", 0, "s"),
    "mrad/s": ("rad", -3, "s"),
    "deg/s": ("deg", 0, "s"),
    "rpm": ("rev", 0, "min"),
}


def unit_mismatch(
    settings: DriveSettings, where: str, index: int, code: int, velocity: bool
) -> str | None:
    """Why a drive's 0x60A8/0x60A9 contradicts the configured unit (None: it agrees, or it is
    a unit code this table does not know, which is logged, not refused)."""
    unit, prefix, per = decode_si_unit(code)
    if velocity:
        wanted, key = _EXPECTED_VELOCITY.get(settings.velocity_unit), "velocity_unit"
        seen = None if unit is None or per is None else (unit, prefix, per)
    else:
        wanted, key = _SI_OF.get(settings.position_unit), "position_unit"
        seen = None if unit is None else (unit, prefix)
    if wanted is None or seen is None or seen == wanted:
        return None
    return (
        f"0x{index:04X} reads 0x{code:08X} ({unit} x 10^{prefix}{'/' + per if velocity else ''}), "
        f"but {where}.{key} is {getattr(settings, key)!r}; set the drive's unit or the config"
    )
