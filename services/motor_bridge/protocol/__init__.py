"""The CANopen and CiA 402 protocol: words, frames, the one PDO layout, the bus-load
arithmetic. Pure."""
