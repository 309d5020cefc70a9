"""hdrive-hil: a hardware-in-the-loop test harness for an H-drive gantry over CAN."""

__version__ = "0.1.0"
