"""Training (Algorithm 1, Appendix B.2): the replay of steps, the jitted trainer (prefill,
epochs of updates and collection, evaluation and its diagnostics), the host loop that drives it
chunk by chunk, and checkpoints of the whole train state."""
