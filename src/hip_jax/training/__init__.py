"""Training (Algorithm 1, Appendix B.2), the method itself: the replay of steps (``replay``), the
jitted trainer (``trainer``: prefill, epochs of updates and collection, evaluation) and the
evaluation's diagnostics (``diagnostics``). The host loop, checkpoints and run folders are
:mod:`hip_jax.runs`."""
