"""pcbgantry: printed-circuit board files to timed gantry motion, dynamics and CAN streams.

Pipeline (each stage a plain data value, see README):
board files -> Layers -> Paths -> Moves -> Plan -> Trajectory -> Loads -> report / CAN.
"""

__version__ = "0.1.0"

import os as _os

# Our matrices are 3x3 to 6x6 (joints, ZOH state models): OpenBLAS's thread pool only adds
# wake-ups to them, which on the CAN path cost ~30 us a cycle (measured on 2 cores). It must be
# set before numpy loads; a value the user set wins.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
