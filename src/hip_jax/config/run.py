"""Environment, training and run configuration: :class:`EnvConfig` (which world and how it
changes, Appendix C), :class:`TrainConfig` (the step-counted protocol, Algorithm 1) and
:class:`Config` (one run; ``hip_jax.training.trainer`` and the command line read it)."""

from __future__ import annotations

import dataclasses
import math

from hip_jax.config.agent import AgentConfig
from hip_jax.config.bundles import MODELS
from hip_jax.config.fields import set_int

# When the perturbation values change (Appendix C; hip_jax.envs.perturbations uses these too):
# "none" (nominal), "inter" (at every reset), "intra" (also every ``period`` environment steps).
SCHEDULES = ("none", "inter", "intra")
DEFAULT_PERIOD = 200
EVAL_TASKS = ("fixed", "random")

# the AgentConfig fields of the world-model and critic options (DreamerV3's recipe), written to
# config.json only where they are not at their defaults (Config.to_dict)
MODEL_OPTIONS = ("model",) + tuple(k for k in MODELS["dreamerv1"]
                                   if k not in ("free_nats", "target_update", "target_tau"))
# TrainConfig fields added after run folders existed that change nothing the run computes,
# written to config.json only where they are set (Config.to_dict)
TRAIN_OPTIONS = ("video_every",)


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Which environment, which non-stationarity (Appendix C), and the action repeat R.

    name: an entry of ``hip_jax.envs.names()``; perturbations: families (``hip_jax.envs``);
    schedule: ``"none"``, ``"inter"`` (resampled at every reset) or ``"intra"`` (also every
    ``period`` environment steps); ranges: ``((family, (low, high)), ...)`` overrides of the
    paper's ranges; levels: 0 (values continuous in their range, the paper) or k >= 2 (uniform
    over k evenly spaced values of each range, ends included: a reduced task set). The name
    and families are checked against the registry by ``envs.make``
    when the trainer is built, before anything compiles. MuJoCo solver options, passed to
    ``envs.make`` under the same names (``hip_jax.envs.solver``): solver_iterations,
    ls_iterations (0 = the environment's default, ``envs.locomotion.SOLVER_DEFAULTS``; 100 and 50
    are Gymnasium's exact setting), eulerdamp (False disables MuJoCo's implicit joint damping of
    the Euler integrator: HalfCheetah only).
    """

    name: str = "halfcheetah"
    perturbations: tuple = ()
    schedule: str = "none"
    period: int = DEFAULT_PERIOD
    ranges: tuple = ()
    levels: int = 0
    action_repeat: int = 2
    solver_iterations: int = 0
    ls_iterations: int = 0
    eulerdamp: bool = True

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"EnvConfig.name={self.name!r} is invalid: allowed a non-empty "
                             "environment name (see hip_jax.envs.names())")
        object.__setattr__(self, "perturbations", tuple(self.perturbations))
        if not all(isinstance(p, str) for p in self.perturbations):
            raise ValueError(f"EnvConfig.perturbations={self.perturbations!r} is invalid: "
                             "allowed a tuple of family names")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"EnvConfig.schedule={self.schedule!r} is invalid: allowed one of "
                             f"{SCHEDULES}")
        set_int(self, "period", 1)
        set_int(self, "action_repeat", 1)
        set_int(self, "levels", 0)
        if self.levels == 1:
            raise ValueError("EnvConfig.levels=1 is invalid: allowed 0 (continuous values) or an "
                             "integer >= 2")
        for name in ("solver_iterations", "ls_iterations"):
            set_int(self, name, 0, "an integer >= 1, or 0 for the environment's default")
        if not isinstance(self.eulerdamp, bool):
            raise ValueError(f"EnvConfig.eulerdamp={self.eulerdamp!r} is invalid: allowed True "
                             "(MuJoCo's default) or False")
        if isinstance(self.ranges, dict):
            object.__setattr__(self, "ranges", tuple(sorted(self.ranges.items())))
        ranges = []
        for item in self.ranges:
            try:
                family, (low, high) = item
                low, high = float(low), float(high)
            except (TypeError, ValueError):
                raise ValueError(f"EnvConfig.ranges={self.ranges!r} is invalid: allowed "
                                 "((family, (low, high)), ...)") from None
            if not low <= high:
                raise ValueError(f"EnvConfig.ranges[{family!r}]=({low}, {high}) is invalid: "
                                 "allowed low <= high")
            ranges.append((str(family), (low, high)))
        object.__setattr__(self, "ranges", tuple(ranges))


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """The schedule of Algorithm 1 (Appendix B.2), counted in environment steps as in Dreamer v1,
    and the run's bookkeeping.

    Every field, with its meaning: ``docs/options.md`` ("TrainConfig").
    """

    num_envs: int = 1
    train_steps: int = 100
    epoch_steps: int = 0
    seed_steps: int = 5000
    env_steps: int = 1_000_000
    eval_every: int = 25
    eval_episodes: int = 10
    eval_tasks: str = "fixed"
    context_warmup: bool = False
    episode_length: int = 0
    replay_steps: int = 0
    checkpoint_every: int = 1
    keep_checkpoints: int = 3
    video_every: int = 0

    def __post_init__(self):
        for name in ("num_envs", "train_steps", "seed_steps", "env_steps", "eval_every",
                     "eval_episodes", "checkpoint_every"):
            set_int(self, name, 1)
        set_int(self, "keep_checkpoints", 2, "an integer >= 2 (a damaged latest checkpoint falls "
             "back to the one before)")
        for name in ("epoch_steps", "episode_length", "replay_steps"):
            set_int(self, name, 0)
        set_int(self, "video_every", 0, "an integer >= 1 (a clip every that many evaluations), "
                "or 0 for none")
        if self.eval_tasks not in EVAL_TASKS:
            raise ValueError(f"TrainConfig.eval_tasks={self.eval_tasks!r} is invalid: allowed one "
                             f"of {EVAL_TASKS}")
        if not isinstance(self.context_warmup, bool):
            raise ValueError(f"TrainConfig.context_warmup={self.context_warmup!r} is invalid: "
                             "allowed true or false")

    def episode_env_steps(self, env_episode_length: int) -> int:
        if self.episode_length and self.episode_length > env_episode_length:
            raise ValueError(f"TrainConfig.episode_length={self.episode_length} is invalid: "
                             f"allowed 0 or at most the environment's {env_episode_length}")
        return self.episode_length or env_episode_length

    def episode_steps(self, env_episode_length: int, action_repeat: int) -> int:
        """Agent steps of a whole (evaluation) episode."""
        return -(-self.episode_env_steps(env_episode_length) // action_repeat)

    def epoch_agent_steps(self, env_episode_length: int, action_repeat: int) -> int:
        """Agent steps collected per environment in one epoch."""
        env = self.epoch_steps or self.episode_env_steps(env_episode_length)
        return -(-env // action_repeat)

    def prefill_agent_steps(self, action_repeat: int) -> int:
        """Agent steps of random actions per environment before training."""
        return -(-self.seed_steps // (self.num_envs * action_repeat))

    def num_epochs(self, env_episode_length: int, action_repeat: int) -> int:
        per_epoch = self.num_envs * self.epoch_agent_steps(env_episode_length,
                                                           action_repeat) * action_repeat
        seed = self.num_envs * self.prefill_agent_steps(action_repeat) * action_repeat
        return max(1, math.ceil((self.env_steps - seed) / per_epoch))

    def num_chunks(self, env_episode_length: int, action_repeat: int) -> int:
        return math.ceil(self.num_epochs(env_episode_length, action_repeat) / self.eval_every)

    def replay_capacity(self, env_episode_length: int, action_repeat: int) -> int:
        """Rows per environment: the whole run's agent steps, plus one row per episode start
        for episodes averaging at least two agent steps (and the two forced starts)."""
        if self.replay_steps:
            return self.replay_steps
        total = (self.prefill_agent_steps(action_repeat) + self.num_epochs(
            env_episode_length, action_repeat) * self.epoch_agent_steps(env_episode_length,
                                                                        action_repeat))
        return total + -(-total // 2) + 2


@dataclasses.dataclass(frozen=True)
class Config:
    """One run: environment, agent and training configuration, and the experiment's name."""

    env: EnvConfig = EnvConfig()
    agent: AgentConfig = AgentConfig()
    train: TrainConfig = TrainConfig()
    name: str = "custom"

    def to_dict(self) -> dict:
        """The config as plain data (``config.json``). The agent's world-model and critic
        options (``MODELS``' fields added with them, and ``model``) and the ``TRAIN_OPTIONS``
        are listed only where they differ from their defaults, so that a run without them
        writes the ``config.json`` it wrote before they existed, and run folders of that time
        resume; :meth:`from_dict` fills the defaults back in."""
        d = dataclasses.asdict(self)
        for part, default, names in (("agent", AgentConfig(), MODEL_OPTIONS),
                                     ("train", TrainConfig(), TRAIN_OPTIONS)):
            for name in names:
                if d[part][name] == getattr(default, name):
                    del d[part][name]
        return d

    @staticmethod
    def from_dict(d: dict) -> Config:
        def ranges(r):
            return tuple((f, tuple(b)) for f, b in r)

        env = dict(d.get("env", {}))
        if "ranges" in env:
            env["ranges"] = ranges(env["ranges"])
        return Config(env=EnvConfig(**env), agent=AgentConfig(**d.get("agent", {})),
                      train=TrainConfig(**d.get("train", {})), name=d.get("name", "custom"))
