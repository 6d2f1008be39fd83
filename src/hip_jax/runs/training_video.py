"""Clips of the evaluation episodes during training (``train.video_every=K``, off by default).

Every K-th evaluation (Algorithm 1, lines 39-43) the run replays that evaluation's episodes
with the joint positions recorded, renders each seed's first :data:`EPISODES` side by side on
the host (``hip_jax.report.video``: a caption with the task and the running return), and writes
``seed_<k>/videos/eval_<env steps>.mp4`` and a TensorBoard video (``eval/video``, half size).
The episodes are the evaluation's own: the chunk's evaluation key, re-derived from the key the
chunk started from (``training.evaluation.chunk_keys``), so a clip shows the returns the log
holds. The replay is a separate program, compiled at the first clip, so nothing the run
computes changes.
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from hip_jax.report import video
from hip_jax.training import evaluation

EPISODES = 2  # per seed and clip, side by side
TAG = "eval/video"


class TrainingVideo:
    """The clips of one run; ``every`` 0 makes every method a no-op."""

    def __init__(self, run):
        self.run = run
        self.every = run.config.train.video_every
        self._replay = None

    def check(self) -> None:
        """An OpenGL backend for MuJoCo's renderer, before anything compiles (``RenderError``)."""
        if self.every:
            video.renderer(self.run.trainer.env.mj_model, 16, 16).close()

    def due(self, chunk: int) -> bool:
        return bool(self.every) and (chunk + 1) % self.every == 0

    def record(self, key_before, active: int, state, seed_dirs, writers, env_steps: int,
               gather, main: bool) -> list[Path]:
        """Render the evaluation of the chunk that started from the seeds' ``key_before`` with
        ``active`` epochs and ended in ``state``; the files written (none off process 0)."""
        trainer = self.run.trainer
        if self._replay is None:
            self._replay = self.run._jit(jax.vmap(
                lambda agent, key: evaluation.episodes(trainer, agent, key, evaluation.Tasks(),
                                                       1, video=True)), "video")
        keys = jax.vmap(lambda k: evaluation.chunk_keys(k, active)[1])(key_before)
        out = gather(self._replay(state.agent, keys))
        if not main:
            return []
        cfg, env = self.run.config, trainer.env
        rate = video.fps(env, cfg.env.action_repeat)
        written = []
        for s, d in enumerate(seed_dirs):
            clips = []
            for e in range(min(EPISODES, cfg.train.eval_episodes)):
                label = env.task_label(np.asarray(out["task"][s, e])) or f"episode {e}"
                clips.append(video.render_episode(env.mj_model, out, s, e, cfg.env.action_repeat,
                                                  f"{d.name} {env_steps} steps {label}"))
            frames = video.grid([clips])
            folder = d / "videos"
            folder.mkdir(parents=True, exist_ok=True)
            written += video.save(frames, folder / f"eval_{env_steps:08d}", rate, gif=False)
            if writers:  # [N, T, C, H, W]
                clip = np.transpose(frames[None, :, ::2, ::2], (0, 1, 4, 2, 3))
                writers[s].add_video(TAG, clip, env_steps, fps=rate)
                writers[s].flush()
        return written
