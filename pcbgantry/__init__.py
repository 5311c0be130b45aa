"""pcbgantry: printed-circuit board files to timed gantry motion, dynamics and CAN streams.

Pipeline (each stage a plain data value, see README):
board files -> Layers -> Paths -> Moves -> Plan -> Trajectory -> Loads -> report / CAN.
"""

__version__ = "0.1.0"
