"""The host side of a run: compile once, step the jitted trainer chunk by chunk, log, checkpoint.

The run folder's layout and files are those of :mod:`hip_jax.training.run_folder`.

The last record of every chunk in ``metrics.jsonl`` carries the evaluation: every key the
trainer's evaluation returns (``eval_return``, ``eval_return_std``, ``eval_length`` and the
diagnostics of :mod:`hip_jax.training.diagnostics`: ``eval_reward_mse``, and for HiP-Dreamer
``task_var_start``/``_mid``/``_end`` and ``task_r2``); the other records of the chunk hold
``null`` for them.

Running again on an existing folder resumes from its last complete checkpoint (metrics written
after it are dropped and recomputed, so a resumed run logs what an uninterrupted one would). A
non-finite loss or parameter stops the run with :class:`NonFiniteError` naming the quantity, the
seed and the epoch. Seeds may be placed on a mesh over several devices (``devices``), of one host
or, after ``jax.distributed.initialize()``, of several: every process then runs this same code on
its share of the seeds, the metrics are gathered to every process, process 0 writes the logs,
and all processes write the (global) checkpoint together through orbax. The run folder must be
on a file system all hosts share.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import time
from pathlib import Path

import jax
import numpy as np

from hip_jax.checks import check_int
from hip_jax.config import Config
from hip_jax.training import run_folder
from hip_jax.training.checkpoint import Checkpointer
from hip_jax.training.trainer import Trainer


class NonFiniteError(RuntimeError):
    """A loss, metric or parameter became NaN or infinite."""


class RunFolderError(ValueError):
    """The run folder holds another run (a different config, number of seeds or format)."""


FOLDER_FORMAT = run_folder.FORMAT
LATENTS_KEY = 0x1A7E  # folded into a seed's final key for the latent recording


def seed_ids(seeds: int, offset: int = 0) -> np.ndarray:
    return np.arange(offset, offset + seeds, dtype=np.uint32)


def keys_of(ids) -> jax.Array:
    """Seed ``k`` always gets ``key(k)``: the same seed gives the same run, however many run."""
    return jax.vmap(jax.random.key)(ids)


def seed_keys(seeds: int, offset: int = 0) -> jax.Array:
    return keys_of(seed_ids(seeds, offset))


BARRIER_TIMEOUT_S = 3600  # how long a process waits for the others before a gather
_BARRIER_CALLS = itertools.count()


def _barrier(name: str, timeout_s: int = BARRIER_TIMEOUT_S) -> None:
    """Wait until every process gets here (the coordination service's barrier, no collective).

    XLA's CPU (gloo) collectives give up after 30 s when one process reaches its first
    collective long before the others, as happens when compile times differ by more than that
    on a busy machine; a barrier in front of each gather makes the skew harmless.
    """
    from jax._src import distributed  # the client jax.distributed.initialize() made

    client = getattr(getattr(distributed, "global_state", None), "client", None)
    if client is not None:  # ids must be unique: every process counts its calls the same way
        client.wait_at_barrier(f"{name}#{next(_BARRIER_CALLS)}", timeout_s * 1000)


def _to_host(tree, name: str = "gather"):
    """NumPy values of a (seed-sharded) pytree, every seed, on every process.

    ``name``: what the processes wait for, in a barrier's id (several processes only).
    """
    if jax.process_count() == 1:
        return jax.device_get(tree)
    from jax.experimental import multihost_utils

    jax.block_until_ready(tree)  # this process's part is done: the gather itself is quick
    _barrier(f"hip_jax/{name}")
    return multihost_utils.process_allgather(tree, tiled=True)


def _mesh_sharding(devices, seeds: int):
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    devices = list(devices)
    if seeds % len(devices):
        raise ValueError(f"seeds={seeds} is invalid on {len(devices)} devices: allowed a "
                         f"multiple of {len(devices)}")
    return NamedSharding(Mesh(np.array(devices), ("seed",)), PartitionSpec("seed"))


def first_nonfinite(epoch_metrics: dict, first_epoch: int) -> str | None:
    """A message naming the first non-finite quantity (by epoch, then seed), or None."""
    names = sorted(epoch_metrics)
    values = {k: np.asarray(epoch_metrics[k]) for k in names}  # [S, K]
    seeds, epochs = values[names[0]].shape[:2]
    for e in range(epochs):
        for s in range(seeds):
            if "params_finite" in values and values["params_finite"][s, e] < 1:
                return (f"non-finite parameter (world model, actor or critic) at epoch "
                        f"{first_epoch + e + 1}, seed {s}")
            for k in names:
                if not np.isfinite(values[k][s, e]):
                    return f"non-finite {k} at epoch {first_epoch + e + 1}, seed {s}"
    return None


@dataclasses.dataclass
class Run:
    """One agent of one experiment, ``seeds`` seeds vmapped (seed ids ``offset..``)."""

    config: Config
    seeds: int
    run_dir: Path
    offset: int = 0
    devices: tuple = ()
    progress: bool = True

    def __post_init__(self):
        self.run_dir = Path(self.run_dir)
        check_int("seeds", self.seeds)
        self.trainer = Trainer(self.config)  # validates the environment before compiling
        # any devices given (one included) go through the mesh: the same code path at every size
        self.sharding = _mesh_sharding(self.devices, self.seeds) if self.devices else None

    # ------------------------------------------------------------------------------ helpers
    def _jit(self, fn):
        if self.sharding is None:
            return jax.jit(fn)
        return jax.jit(fn, in_shardings=self.sharding, out_shardings=self.sharding)

    def _jit_chunk(self, fn):
        """``fn(state, active)``: the state on the seed mesh, ``active`` replicated."""
        if self.sharding is None:
            return jax.jit(fn)
        from jax.sharding import NamedSharding, PartitionSpec

        replicated = NamedSharding(self.sharding.mesh, PartitionSpec())
        jitted = jax.jit(fn, in_shardings=(self.sharding, replicated),
                         out_shardings=self.sharding)

        def call(state, active):
            host = np.asarray(active)
            active = jax.make_array_from_callback(host.shape, replicated, lambda i: host[i])
            return jitted(state, active)

        return call

    def _seed_dirs(self):
        return [run_folder.seed_dir(self.run_dir, self.offset + s) for s in range(self.seeds)]

    def _write_config(self):
        self.run_dir.mkdir(parents=True, exist_ok=True)
        record = dict(config=json.loads(json.dumps(self.config.to_dict())), seeds=self.seeds,
                      offset=self.offset, jax=jax.__version__,
                      device=jax.devices()[0].device_kind, format=FOLDER_FORMAT)
        if jax.process_index() != 0:  # process 0 checks and writes
            return
        old = run_folder.read_json(self.run_dir, run_folder.CONFIG)
        if old is not None:
            if old.get("format") != FOLDER_FORMAT:
                raise RunFolderError(
                    f"run folder {self.run_dir} was written by an older hip_jax (format "
                    f"{old.get('format', 1)}: whole episodes per epoch; this version counts "
                    f"epochs in environment steps, format {FOLDER_FORMAT}): its checkpoints "
                    "cannot be resumed. Choose another --out or delete the folder")
            if old.get("config") != record["config"] or old.get("seeds") != self.seeds:
                raise RunFolderError(f"run folder {self.run_dir} holds a different config or "
                                     "seed count: choose another --out or delete it")
        run_folder.write_json(self.run_dir, run_folder.CONFIG, record, indent=2, sort_keys=True)

    # ------------------------------------------------------------------------------ the run
    def execute(self, max_chunks: int | None = None) -> dict | None:
        """Run (or resume) to the end; returns the final per-seed evaluation returns.

        ``max_chunks``: stop after that many chunks in this call (as a preempted job would) and
        return None; calling again resumes from the last checkpoint.
        """
        cfg, trainer = self.config, self.trainer
        self._write_config()
        done = run_folder.read_json(self.run_dir, run_folder.DONE)
        if done is not None:
            return done
        # the seed ids (plain integers, the same on every process) go in; keys are made inside
        ids = seed_ids(self.seeds, self.offset)
        if self.sharding is not None:
            ids = jax.make_array_from_callback(ids.shape, self.sharding, lambda i: ids[i])
        init = self._jit(lambda i: jax.vmap(trainer.init)(keys_of(i)))
        chunk = self._jit_chunk(jax.vmap(trainer.chunk, in_axes=(0, None)))
        ckpt = Checkpointer(self.run_dir / run_folder.CHECKPOINTS,
                            max_to_keep=cfg.train.keep_checkpoints)
        start = ckpt.latest_step() or 0
        history: list = []  # per chunk: the evaluation returns of every seed
        if start:
            template = jax.eval_shape(init, ids)
            if self.sharding is not None:
                template = jax.tree_util.tree_map(
                    lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=self.sharding),
                    template)
            state, meta = ckpt.restore(start, like=template)
            history = list(meta.get("eval_history", []))
        else:
            state = init(ids)
        seed_dirs = self._seed_dirs()
        epochs_per_chunk = cfg.train.eval_every
        main = jax.process_index() == 0  # the process that writes logs (all write checkpoints)
        for d in seed_dirs if main else ():
            d.mkdir(parents=True, exist_ok=True)
            run_folder.truncate_metrics(d / run_folder.METRICS, start * epochs_per_chunk)
        writers = _tensorboard(seed_dirs) if main else []
        steps_per_epoch = cfg.train.num_envs * trainer.epoch_steps * cfg.env.action_repeat
        done_epochs = min(start * epochs_per_chunk, trainer.num_epochs)
        bar = _progress(self.progress and main, trainer.num_epochs * steps_per_epoch * self.seeds,
                        done_epochs * steps_per_epoch * self.seeds, f"{cfg.name}")
        final = None
        try:
            for c in range(start, trainer.num_chunks):
                if max_chunks is not None and c - start >= max_chunks:
                    return None
                t0 = time.perf_counter()
                active = np.asarray(trainer.active_epochs(c))
                state, metrics = chunk(state, active)
                metrics = _to_host(metrics, f"{self.run_dir}/chunk_{c}")
                seconds = time.perf_counter() - t0
                n_active = int(active.sum())  # the last chunk stops at the budget
                epochs = {k: np.asarray(v)[:, :n_active] for k, v in metrics["epochs"].items()}
                evaluation = {k: np.asarray(v) for k, v in metrics["eval"].items()}
                evaluation.update(task_level_metrics(trainer.env, metrics["episodes"]))
                problem = first_nonfinite(epochs, c * epochs_per_chunk)
                if problem:
                    raise NonFiniteError(f"{cfg.name}: {problem}; run stopped (last good "
                                         f"checkpoint: chunk {ckpt.latest_step()})")
                if main:
                    self._log(c, epochs, evaluation, seed_dirs, writers, seconds)
                final = evaluation["eval_return"]
                history.append([float(x) for x in final])
                if (c + 1) % cfg.train.checkpoint_every == 0 or c + 1 == trainer.num_chunks:
                    ckpt.save(c + 1, state, metadata=dict(
                        chunk=c + 1, epoch=min((c + 1) * epochs_per_chunk, trainer.num_epochs),
                        name=cfg.name, eval_history=history))
                if bar is not None:
                    bar.update(n_active * steps_per_epoch * self.seeds)
                    bar.set_postfix(eval=f"{np.mean(final):.1f}", chunk_s=f"{seconds:.1f}")
            ckpt.wait()
        finally:
            ckpt.close()
            if bar is not None:
                bar.close()
            for w in writers:
                w.close()
        self._record_latents(state, main)
        if final is None:  # everything was done already: read back the last evaluation
            final = [run_folder.last_eval(d / run_folder.METRICS) for d in seed_dirs]
        result = dict(final_eval_return=[float(x) for x in np.asarray(final)],
                      seeds=list(range(self.offset, self.offset + self.seeds)))
        if main:
            run_folder.write_json(self.run_dir, run_folder.DONE, result)
        return result

    def _record_latents(self, state, main: bool) -> None:
        """``RUN_DIR/latents.npz``: :meth:`Trainer.record_latents` of every seed of the final
        state (paper, Appendix "Latent Space Visualizations"), one jitted, seed-vmapped call."""
        from hip_jax.report import latents

        trainer = self.trainer
        record = self._jit(jax.vmap(lambda ts: trainer.record_latents(
            ts.agent, jax.random.fold_in(ts.key, LATENTS_KEY))))(state)
        record = _to_host(record, f"{self.run_dir}/latents")
        if not main:
            return
        tasks = getattr(trainer.env, "tasks", None)  # a DMC multi-task env: one-hot skills
        names = tuple(tasks) if tasks and len(tasks) == trainer.env.task_size > 1 else None
        latents.save_latents(self.run_dir / latents.FILE_NAME, record,
                             seed_ids(self.seeds, self.offset),
                             self.config.agent.task_source, self.config.name,
                             self.config.env.name, names)

    def _log(self, c, epochs, evaluation, seed_dirs, writers, seconds):
        per_chunk = self.config.train.eval_every
        k_epochs = next(iter(epochs.values())).shape[1]  # fewer in a last, partial chunk
        for s, d in enumerate(seed_dirs):
            records = []
            for e in range(k_epochs):
                epoch = c * per_chunk + e + 1
                rec = {"epoch": epoch, "chunk": c + 1}
                rec.update({k: _py(v[s, e]) for k, v in epochs.items()})
                if rec.get("train_episodes") == 0:  # no episode ended in this epoch
                    rec["train_return"] = rec["episode_length"] = None
                last = e == k_epochs - 1
                for k, v in evaluation.items():  # the evaluation in the chunk's last record
                    rec[k] = _py(v[s]) if last else None
                if last:
                    rec["chunk_seconds"] = seconds
                records.append(rec)
                if writers:
                    step = int(rec["env_steps"])
                    for k, v in rec.items():
                        if isinstance(v, float):
                            writers[s].add_scalar(k, v, step)
            run_folder.append_metrics(d / run_folder.METRICS, records)
        for w in writers:
            w.flush()


def task_level_metrics(env, episodes: dict) -> dict[str, np.ndarray]:
    """The evaluation per task level: ``eval_return[LABEL]``, ``eval_return_still[LABEL]`` and
    ``eval_action_abs[LABEL]`` ``[S]`` (the mean over the seed's evaluation episodes of that
    level; NaN where a seed played none), ``LABEL`` being ``env.task_label`` of the episode's
    task vector (``target_velocity=2``, a DMC skill), in the order the levels first appear;
    empty where the environment has no task levels."""
    tasks = np.asarray(episodes["task"])  # [S, E, K]
    if tasks.ndim != 3:
        return {}
    labels = [[env.task_label(t) for t in seed] for seed in tasks]
    if any(label is None for seed in labels for label in seed):
        return {}
    order = list(dict.fromkeys(label for seed in labels for label in seed))
    out = {}
    for key, name in (("returns", "eval_return"), ("still", "eval_return_still"),
                      ("action_abs", "eval_action_abs")):
        values = np.asarray(episodes[key], np.float64)  # [S, E]
        for label in order:
            sel = np.array([[lab == label for lab in seed] for seed in labels])
            count = sel.sum(1)
            total = np.where(sel, values, 0.0).sum(1)
            out[f"{name}[{label}]"] = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    return out


def _py(x):
    x = np.asarray(x)
    return int(x) if np.issubdtype(x.dtype, np.integer) else float(x)


def _tensorboard(seed_dirs):
    try:
        from tensorboardX import SummaryWriter
    except ImportError:  # optional at run time
        return []
    return [SummaryWriter(str(d / "tb")) for d in seed_dirs]


def _progress(enabled: bool, total: int, initial: int, desc: str):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit="step", unit_scale=True,
                dynamic_ncols=True, smoothing=0.3)
