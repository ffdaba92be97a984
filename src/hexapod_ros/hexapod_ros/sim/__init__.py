"""The simulated stepper controllers (`hexapod-ros sim-driver`).

`axis` (one controller) and `bus` (the controllers of one or more hexapods on one bus, with
fault injection) are pure simulation; `slcan` is the adapter's line protocol; `server` serves a
`SimBus` over a pseudo-terminal or TCP on 127.0.0.1 with a UNIX-socket control channel;
`process.SimDriverProcess` starts `hexapod-ros sim-driver` as a child process and stops it by pid.
"""
from hexapod_ros.sim.axis import AxisParams, AxisSim  # noqa: F401
from hexapod_ros.sim.bus import FAULT_KINDS, SimBus, default_axis_params  # noqa: F401
