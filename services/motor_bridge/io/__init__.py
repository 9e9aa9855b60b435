"""The bridge's I/O: the CAN hardware, the drives' start-up over SDO, the cycle thread owning
both."""
