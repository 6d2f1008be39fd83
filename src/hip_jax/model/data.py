"""The data the agent learns from (Algorithm 1, Appendix B.2): a :class:`Batch` of B sequences of
L steps, each with the context set of the N transitions before its start (Sec. 3.1). The replay
(:mod:`hip_jax.training.replay`) draws it; the world model and behaviour losses read it.
"""

from __future__ import annotations

import jax
from flax import struct

from hip_jax.context import Context


@struct.dataclass
class Batch:
    """B sequences of L rows and, for each, the N context transitions before its start.

    ``mask[b, l]`` is 1.0 for rows inside the sequence's episode. The context is ordered
    oldest..newest; its newest transition is the one that arrives at the sequence's first
    observation, ``(obs[k-1], action[k], reward[k], obs[k])`` for a start at row k: at acting
    time, too, the FIFO holds the transition into the current observation when ``l`` is inferred
    (the paper's C_l = {t = k-N..k-1} in its indexing (o_t, a_t, r_t, o_{t+1})). Missing
    transitions (before the episode start, or overwritten) have ``ctx_mask`` 0 and zero values.
    """

    obs: jax.Array  # [B, L, O]
    action: jax.Array  # [B, L, A]
    reward: jax.Array  # [B, L]
    terminal: jax.Array  # [B, L]
    task: jax.Array  # [B, L, K]
    mask: jax.Array  # [B, L]
    ctx_obs: jax.Array  # [B, N, O]
    ctx_action: jax.Array  # [B, N, A]
    ctx_reward: jax.Array  # [B, N]
    ctx_next_obs: jax.Array  # [B, N, O]
    ctx_mask: jax.Array  # [B, N]

    @property
    def context(self) -> Context:
        return Context(self.ctx_obs, self.ctx_action, self.ctx_reward, self.ctx_next_obs,
                       self.ctx_mask)
