"""Analyses of the closed loop through its public APIs: margins of the linearised cascade,
the recovery envelope, robustness to plant mismatch, the identification of the tube's W and
the inner loop's hover steps."""
