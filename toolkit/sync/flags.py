"""Bits of the `flags` column of a synced point table (DESIGN.md §4), in one place for the NumPy
pipeline (`toolkit.sync.pipeline`) and its compiled per-point pass (`toolkit.sync._kernels`)."""

FLAG_NO_ANGLE = 1  # no bracketing encoder samples within max_gap_s: angle is NaN
FLAG_UNHOMED = 2  # encoder not homed yet: angle relative to the power-up position
FLAG_PRELOCK = 4  # free-running Livox clock mapped by a fit (prelock="fit")
FLAG_NOMINAL_RATE = 8  # Livox clock rate not measured for this second (median/nominal used)
FLAG_LATE = 16  # packet arrived after later points were written (row out of time order)
FLAG_DISAGREE = 32  # helper register and robust estimator disagree on the whole second
FLAG_EMPTY = 64  # no return (x = y = z = 0), only with keep_empty
FLAG_REPEATED_STAMP = 128  # another packet with different points carries the same stamp: its time is suspect
FLAG_NAMES = {FLAG_NO_ANGLE: "no_angle", FLAG_UNHOMED: "unhomed", FLAG_PRELOCK: "prelock_fit",
              FLAG_NOMINAL_RATE: "nominal_rate", FLAG_LATE: "late", FLAG_DISAGREE: "methods_disagree",
              FLAG_EMPTY: "empty", FLAG_REPEATED_STAMP: "repeated_stamp"}
