"""The paper's geometric step (§3.2): the energy and its Levenberg-Marquardt solve (``solve``: batched;
``kernel``: the energy defined once, compiled with numba), each box's covariance (``uncertainty``) and the
per-image ground height its ground prior uses (``ground``). Imports ``core`` only."""
