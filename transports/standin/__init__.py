"""Hardware stand-ins: the FPGA, the ARM board and the camera daemon, computing with sensor_core
and speaking the ICD over real CAN (python-can), serial ports (pty or device) and UDP sockets, so
that the ground station cannot tell them from the boards."""

from .runner import StandIn, StandInOptions

__all__ = ["StandIn", "StandInOptions"]
