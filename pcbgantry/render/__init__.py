"""Figures and reports. ``profile_plot``: one move's velocity profile (the paper's Fig. 5) and
speed colours for a path preview."""
