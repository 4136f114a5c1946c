"""The leaf every layer compiles through: the verified on-disk cache (``cache``), progress and
wall-clock budgets of long steps (``progress``) and the C compilation of CasADi functions and
sources (``compiler``). It imports nothing else of the package."""
