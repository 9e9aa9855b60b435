"""Building blocks of the simulated drive's object dictionary: one variable, one record or array.

`relative` marks a value that depends on the node id: the EDS writes it as `$NODEID+base`.
"""

from __future__ import annotations

from canopen import ObjectDictionary
from canopen.objectdictionary import UNSIGNED8, ODRecord, ODVariable


def od_var(
    name: str,
    index: int,
    sub: int,
    data_type: int,
    access: str = "rw",
    default=0,
    mappable: bool = False,
    relative: bool = False,
) -> ODVariable:
    var = ODVariable(name, index, sub)
    var.data_type, var.access_type = data_type, access
    var.default, var.pdo_mappable = default, mappable
    if relative:  # the EDS says $NODEID+base; the node's own value is base + id
        var.relative = True
    return var


def od_record(
    od: ObjectDictionary,
    name: str,
    index: int,
    members: list[ODVariable],
    cls=ODRecord,
    count_access: str = "const",
) -> None:
    """A record (or, with cls=ODArray, an array) with its sub-index 0 counting the members."""
    rec = cls(name, index)
    highest = max(m.subindex for m in members)
    rec.add_member(
        od_var("Highest sub-index supported", index, 0, UNSIGNED8, count_access, highest)
    )
    for m in members:
        rec.add_member(m)
    od.add_object(rec)


def od_variables(od: ObjectDictionary, rows) -> None:
    """Plain variables (sub-index 0) from (name, index, data type, access, default, mappable)."""
    for name, index, data_type, access, default, mappable in rows:
        od.add_object(od_var(name, index, 0, data_type, access, default, mappable))
