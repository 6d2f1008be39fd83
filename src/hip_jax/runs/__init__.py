"""The job machinery around Algorithm 1 (DreamerV3 keeps it apart in ``embodied/``): the host loop
that drives the trainer chunk by chunk (``runner``), checkpoints of the whole train state that
survive corruption (``checkpoint``, ``checkpoint_leaves``), one writer per run folder
(``run_lock``), metrics and TensorBoard (``run_log``), SIGTERM and SIGINT (``preemption``), the
runs a study starts, which die with it (``children``), extending a finished run (``extension``)
and several hosts (``multihost``). The run folder's layout and files are
:mod:`hip_jax.run_folder`, which the reports read too."""
