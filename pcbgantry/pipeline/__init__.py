"""The jobs the command line runs, as library calls: ``plan`` (board files or G-code to a timed
plan and OUTDIR's files), ``report`` (a plan's dynamics, power and feasibility, and the HTML
report), ``plandir`` (a plan directory read back exactly)."""
