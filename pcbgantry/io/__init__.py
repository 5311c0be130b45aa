"""Writing files: ``csvformat`` the one table writer (fast fixed-decimal CSV), ``outputs``
atomic writes (a temporary name, then a rename) and OUTDIR's file list."""
