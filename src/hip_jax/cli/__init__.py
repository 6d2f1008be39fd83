"""The commands, in one place: ``run`` (train one agent), ``sweep`` (every agent of an experiment,
with statistics), ``plot`` (curves and tables of finished runs) and ``latents`` (t-SNE panels).
Each is ``python -m hip_jax.<command>`` (the thin modules ``hip_jax/<command>.py`` call these)."""
