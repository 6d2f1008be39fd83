"""The agent (paper Section 3): task inference from a context set (Sec. 3.1), the HiP-RSSM world
model (Sec. 3.2), behaviour learning in imagination (Sec. 3.3), and the agent that ties them
together (Algorithm 1): losses, the update step and the acting policy.

Nothing here knows about environments, replay storage or the host: every function is pure over
pytrees, jit- and vmap-able.
"""
