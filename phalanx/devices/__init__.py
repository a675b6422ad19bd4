"""Device protocols as bytes in and values out, no I/O: the RPLIDAR A1/A2 serial protocol
(:mod:`.rplidar`) and Phalanx's motor line protocol (:mod:`.motor_link`). The pyserial shells
that speak them are in :mod:`phalanx.runtime.serial_port`."""
