"""Motion: from toolpaths and G-code to timed joint motion.

``moves`` the move table (the hand-over value: point-to-point moves in machine mm), ``segment``
toolpaths and G-code programs to moves (placement, joining the parts of a job, travel checks),
``kinematics`` the gantry's DH model (the paper's eqs 1-7), ``profile`` the velocity profile of
a move (eqs 36-42, and the trapezoid and look-ahead beyond them), ``planner`` the timing of a
move table, ``trajectory`` the timed plan sampled at a rate into joint positions.
"""
