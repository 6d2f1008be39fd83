"""The host side of a run: compile once, step the jitted trainer chunk by chunk, log, checkpoint.

Described in full in ``docs/runs.md`` ("The host loop").
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import time
from pathlib import Path

import jax
import numpy as np

from hip_jax import run_folder
from hip_jax.checks import check_int
from hip_jax.config import Config
from hip_jax.run_folder import RunFolderError
from hip_jax.runs import extension, preemption, run_lock
from hip_jax.runs.checkpoint import Checkpointer, NoUsableCheckpointError
from hip_jax.runs.multihost import barrier as _barrier
from hip_jax.runs.multihost import mesh_sharding as _mesh_sharding
from hip_jax.runs.multihost import to_host as _to_host
from hip_jax.runs.preemption import Preempted
from hip_jax.runs.run_log import (
    close_quietly,
    episode_spread_metrics,
    first_nonfinite,
    log_chunk,
    progress,
    task_level_metrics,
    tensorboard,
)
from hip_jax.runs.training_video import TrainingVideo
from hip_jax.training.trainer import Trainer

__all__ = ["NonFiniteError", "Preempted", "Run", "RunFolderError", "RunWriteError",
           "first_nonfinite", "task_level_metrics"]


class NonFiniteError(RuntimeError):
    """A loss, metric or parameter became NaN or infinite."""


class RunWriteError(RuntimeError):
    """Writing the run folder failed (a full disk, an I/O error): the run stopped there."""


FOLDER_FORMAT = run_folder.FORMAT
LATENTS_KEY = 0x1A7E  # folded into a seed's final key for the latent recording


def seed_ids(seeds: int, offset: int = 0) -> np.ndarray:
    return np.arange(offset, offset + seeds, dtype=np.uint32)


def keys_of(ids) -> jax.Array:
    """Seed ``k`` always gets ``key(k)``: the same seed gives the same run, however many run."""
    return jax.vmap(jax.random.key)(ids)


def seed_keys(seeds: int, offset: int = 0) -> jax.Array:
    return keys_of(seed_ids(seeds, offset))


@dataclasses.dataclass
class Run:
    """One agent of one experiment, ``seeds`` seeds vmapped (seed ids ``offset..``)."""

    config: Config
    seeds: int
    run_dir: Path
    offset: int = 0
    devices: tuple = ()
    progress: bool = True
    extend: bool = False  # a folder of the same run with a smaller budget goes on (extension)

    def __post_init__(self):
        self.run_dir = Path(self.run_dir)
        check_int("seeds", self.seeds)
        self.trainer = Trainer(self.config)  # validates the environment before compiling
        self.video = TrainingVideo(self)  # train.video_every
        # any devices given (one included) go through the mesh: the same code path at every size
        self.sharding = _mesh_sharding(self.devices, self.seeds) if self.devices else None

    # ------------------------------------------------------------------------------ helpers
    def _jit(self, fn, name: str = "program"):
        if self.sharding is None:
            return jax.jit(fn)
        return self._synced(jax.jit(fn, in_shardings=self.sharding,
                                    out_shardings=self.sharding), name)

    def _synced(self, jitted, name: str):
        """With several processes: compile ``jitted`` ahead of its first call, then wait for
        the other processes (a barrier) before running it. XLA's CPU (gloo) collectives give up
        when the processes enter a program's first collective more than 30 s apart, as after
        compiles of different lengths on a busy machine (``tests/test_sharding.py`` failed so
        once, 2026-12-16: "Gloo context initialization failed: DEADLINE_EXCEEDED"). One
        process: ``jitted`` itself."""
        if jax.process_count() == 1:
            return jitted
        compiled = {}

        def call(*args):
            if "fn" not in compiled:
                compiled["fn"] = jitted.lower(*args).compile()
                _barrier(f"hip_jax/{self.run_dir}/{name}")
            return compiled["fn"](*args)

        call.jitted = jitted  # for jax.eval_shape (a template), which must not compile
        return call

    def _jit_chunk(self, fn):
        """``fn(state, active)``: the state on the seed mesh, ``active`` replicated."""
        if self.sharding is None:
            return jax.jit(fn)
        from jax.sharding import NamedSharding, PartitionSpec

        replicated = NamedSharding(self.sharding.mesh, PartitionSpec())
        jitted = self._synced(jax.jit(fn, in_shardings=(self.sharding, replicated),
                                      out_shardings=self.sharding), "chunk")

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
            if (old.get("config") != record["config"] or old.get("seeds") != self.seeds
                    or old.get("offset") != self.offset):  # the checkpoints hold its seeds
                if not self.extend:
                    raise RunFolderError(
                        f"run folder {self.run_dir} holds a different config, seed count or "
                        "first seed "
                        f"({'; '.join(extension.differences(old, record, 6))}): choose another "
                        "--out or delete it (or, to continue it to a larger train.env_steps, "
                        "add --extend)")
                record = extension.check(self.run_dir, old, record)
                with self._writing("done.json", lambda: None):  # the run is not done any more
                    (self.run_dir / run_folder.DONE).unlink(missing_ok=True)
            record.setdefault("extended", old.get("extended", []))
        with self._writing("config.json", lambda: None):
            run_folder.write_json(self.run_dir, run_folder.CONFIG, record, indent=2,
                                  sort_keys=True)

    # ------------------------------------------------------------------------------ the run
    def execute(self, max_chunks: int | None = None) -> dict | None:
        """Run (or resume) to the end; returns the final per-seed evaluation returns.

        ``max_chunks``: stop after that many chunks in this call (as a preempted job would) and
        return None; calling again resumes from the last checkpoint. SIGTERM and SIGINT stop the
        run at the next chunk boundary with a checkpoint and raise :class:`Preempted` (during the
        last chunk they let the run finish: nothing would be left to resume). With
        ``train.video_every`` and no OpenGL backend, ``RenderError`` before anything compiles.
        """
        self.video.check()
        with preemption.catch_signals() as stop:
            lock = self._take_folder()
            try:
                return self._execute(stop, lock, max_chunks)
            finally:
                if lock is not None:
                    lock.release()

    def _take_folder(self) -> run_lock.RunLock | None:
        """Create the run folder and take its lock (process 0), before anything compiles:
        :class:`RunFolderError` when it cannot be created or written, or another process
        holds it."""
        try:
            self.run_dir.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise RunFolderError(f"run folder {self.run_dir} cannot be created: "
                                 f"{err.strerror or err}") from None
        lock, problem = None, None
        if jax.process_index() == 0:
            try:
                lock = run_lock.acquire(self.run_dir)
            except OSError as err:
                problem = RunFolderError(f"run folder {self.run_dir} is not writable: "
                                         f"{err.strerror or err}")
            except RunFolderError as err:
                problem = err
        if jax.process_count() > 1:  # the others go on only if process 0 holds the folder
            held = _to_host(np.asarray([problem is None], np.int32), f"{self.run_dir}/lock")
            if not np.all(held) and problem is None:
                problem = RunFolderError(f"run folder {self.run_dir}: process 0 could not take "
                                         "it (see its error)")
        if problem is not None:
            if lock is not None:
                lock.release()
            raise problem
        return lock

    @contextlib.contextmanager
    def _writing(self, what: str, last_checkpoint):
        """Turn an ``OSError`` of a write into :class:`RunWriteError` naming what failed."""
        try:
            yield
        except OSError as err:
            last = last_checkpoint()
            kept = (f"last complete checkpoint: chunk {last}; the metrics and checkpoints before "
                    "are intact" if last is not None else "no checkpoint yet")
            raise RunWriteError(
                f"{self.config.name}: writing {what} in {self.run_dir} failed: {err}; run "
                f"stopped ({kept}): free the disk and rerun the same command to resume") from err

    def _restore(self, ckpt: Checkpointer, init, ids):
        """``(start chunk, state, evaluation history)``: the latest usable checkpoint (damaged
        later ones set aside, :meth:`Checkpointer.set_aside`), or a fresh state."""
        if ckpt.latest_step() is None:
            return 0, self._placed(init(ids)), []
        several = jax.process_count() > 1
        if jax.process_index() == 0:  # the last chunk of a smaller budget (extension) is not
            short = extension.partial_chunks(  # a state of this run: go on from the one before
                ckpt, self.config.train.eval_every, self.trainer.num_epochs)
            with self._writing("checkpoints", ckpt.latest_step):
                for step in short:
                    ckpt.set_aside(step, extension.SET_ASIDE)
        if several:
            _barrier(f"hip_jax/{self.run_dir}/partial_chunks")
        if ckpt.latest_step() is None:  # the old run was one short chunk: start over
            return 0, self._placed(init(ids)), []
        template = jax.eval_shape(getattr(init, "jitted", init), ids)
        if self.sharding is not None:
            template = jax.tree_util.tree_map(
                lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=self.sharding), template)
        saved = template  # a checkpoint of a smaller budget has a smaller replay (extension)
        template = lambda step: extension.template_for(saved, ckpt.metadata(step)[1])  # noqa: E731
        agree = (lambda ok: bool(np.all(_to_host(np.asarray([ok], np.int32),
                                                 f"{self.run_dir}/restore")))) if several else None
        try:
            start, state, meta, damaged = ckpt.restore_latest_valid(template, agree=agree)
        except NoUsableCheckpointError as err:
            raise RunFolderError(f"{err}: delete {ckpt.directory} to start the run over"
                                 ) from None
        if damaged and jax.process_index() == 0:
            with self._writing("checkpoints", lambda: start):
                for step in damaged:
                    ckpt.set_aside(step)
        if damaged and several:
            _barrier(f"hip_jax/{self.run_dir}/set_aside")
        grown = extension.grow(state, self.trainer.capacity)
        if grown is not state and self.sharding is not None:  # the chunk takes the seed mesh
            grown = jax.device_put(grown, self.sharding)
        return start, self._placed(grown), list(meta.get("eval_history", []))

    def _placed(self, state):
        """``state`` with every leaf committed to the run's device, fresh or restored alike.
        Restored arrays are committed (the checkpoint puts each on a device); a jitted init's
        outputs from host inputs are not, and ``jax.jit`` lowers the chunk differently for the
        two (sharding annotations on its arguments), so a resumed run missed the persistent
        compilation cache and compiled its chunk again: minutes per resume on these cores and
        on a GPU (found 2026-12-24). ``device_put`` to the device they are on aliases the buffers
        (no copy). With a mesh (``devices``) init and restore both place on it already."""
        if self.sharding is not None:
            return state
        return jax.device_put(state, jax.devices()[0])

    def _execute(self, stop, lock, max_chunks):
        cfg, trainer = self.config, self.trainer
        self._write_config()
        done = run_folder.read_json(self.run_dir, run_folder.DONE)
        if done is not None:
            return done
        # the seed ids (plain integers, the same on every process) go in; keys are made inside
        ids = seed_ids(self.seeds, self.offset)
        if self.sharding is not None:
            ids = jax.make_array_from_callback(ids.shape, self.sharding, lambda i: ids[i])
        init = self._jit(lambda i: jax.vmap(trainer.init)(keys_of(i)), "init")
        chunk = self._jit_chunk(jax.vmap(trainer.chunk, in_axes=(0, None)))
        ckpt = Checkpointer(self.run_dir / run_folder.CHECKPOINTS,
                            max_to_keep=cfg.train.keep_checkpoints)

        def last_checkpoint():  # the latest complete one, once a save in flight is done
            with contextlib.suppress(Exception):
                ckpt.wait()
            return ckpt.latest_step()

        writing = lambda what: self._writing(what, last_checkpoint)
        gather = lambda x: _to_host(x, f"{self.run_dir}/stop")
        main = jax.process_index() == 0  # the process that writes logs (all write checkpoints)
        seed_dirs = self._seed_dirs()
        epochs_per_chunk = cfg.train.eval_every
        bar, writers, final, paused = None, [], None, False
        try:
            start, state, history = self._restore(ckpt, init, ids)
            with writing("metrics"):
                for d in seed_dirs if main else ():
                    d.mkdir(parents=True, exist_ok=True)
                    run_folder.truncate_metrics(d / run_folder.METRICS, start * epochs_per_chunk)
            writers = tensorboard(seed_dirs) if main else []
            steps_per_epoch = cfg.train.num_envs * trainer.epoch_steps * cfg.env.action_repeat
            done_epochs = min(start * epochs_per_chunk, trainer.num_epochs)
            bar = progress(self.progress and main,
                           trainer.num_epochs * steps_per_epoch * self.seeds,
                           done_epochs * steps_per_epoch * self.seeds, f"{cfg.name}")
            for c in range(start, trainer.num_chunks):
                if max_chunks is not None and c - start >= max_chunks:
                    paused = True
                    break
                t0 = time.perf_counter()
                active = np.asarray(trainer.active_epochs(c))
                key_before = state.key if self.video.due(c) else None  # a clip re-derives its keys
                state, metrics = chunk(state, active)
                metrics = _to_host(metrics, f"{self.run_dir}/chunk_{c}")
                seconds = time.perf_counter() - t0
                n_active = int(active.sum())  # the last chunk stops at the budget
                epochs = {k: np.asarray(v)[:, :n_active] for k, v in metrics["epochs"].items()}
                evaluation = {k: np.asarray(v) for k, v in metrics["eval"].items()}
                evaluation.update(episode_spread_metrics(metrics["episodes"]))
                evaluation.update(task_level_metrics(trainer.env, metrics["episodes"]))
                problem = first_nonfinite(epochs, c * epochs_per_chunk)
                if problem:
                    raise NonFiniteError(f"{cfg.name}: {problem}; run stopped (last good "
                                         f"checkpoint: chunk {last_checkpoint()})")
                if lock is not None and not lock.held():
                    raise RunFolderError(f"run folder {self.run_dir}: its lock was taken over by "
                                         "another process; this one stops without writing")
                if main:
                    with writing("metrics"):
                        log_chunk(c, epochs_per_chunk, epochs, evaluation, seed_dirs, writers,
                                  seconds)
                if self.video.due(c):
                    with writing("a clip"):
                        self.video.record(key_before, n_active, state, seed_dirs, writers,
                                          int(epochs["env_steps"][0, -1]),
                                          lambda x: _to_host(x, f"{self.run_dir}/video_{c}"),
                                          main)
                final = evaluation["eval_return"]
                history.append([float(x) for x in final])
                signum = preemption.agree(stop.signum or 0, gather)
                last = c + 1 == trainer.num_chunks
                if (c + 1) % cfg.train.checkpoint_every == 0 or last or signum:
                    with writing("a checkpoint"):
                        ckpt.save(c + 1, state, metadata=dict(
                            chunk=c + 1, name=cfg.name, eval_history=history,
                            epoch=min((c + 1) * epochs_per_chunk, trainer.num_epochs)))
                if bar is not None:
                    bar.update(n_active * steps_per_epoch * self.seeds)
                    bar.set_postfix(eval=f"{np.mean(final):.1f}", chunk_s=f"{seconds:.1f}")
                if signum and not last:  # a signal in the last chunk: the run finishes
                    with writing("a checkpoint"):
                        ckpt.wait()
                    raise Preempted(signum, c + 1, trainer.num_chunks, str(self.run_dir))
            with writing("a checkpoint"):
                ckpt.wait()
        except BaseException:  # the first error is the one to report
            close_quietly(ckpt, bar, writers)
            raise
        with writing("a checkpoint"):
            close_quietly(ckpt, bar, writers, quiet=False)
        if paused:
            return None
        with writing("the latents"):
            self._record_latents(state, main)
        if final is None:  # everything was done already: read back the last evaluation
            final = [run_folder.last_eval(d / run_folder.METRICS) for d in seed_dirs]
        result = dict(final_eval_return=[float(x) for x in np.asarray(final)],
                      seeds=list(range(self.offset, self.offset + self.seeds)))
        if main:
            with writing("done.json"):
                run_folder.write_json(self.run_dir, run_folder.DONE, result)
        return result

    def record_latents(self) -> Path:
        """``RUN_DIR/latents.npz`` from the newest usable checkpoint, as a finished run records
        it at its end: for a run stopped before its budget (preempted, or a study cut at its
        stop time), whose last chunk's state is that checkpoint. Nothing is trained; only that
        file is written. :class:`RunFolderError` when the folder has no checkpoint."""
        from hip_jax.report import latents

        _, state, _ = self.restore_latest("record the latents from")
        self._record_latents(state, jax.process_index() == 0)
        return self.run_dir / latents.FILE_NAME

    def restore_latest(self, why: str = "restore") -> tuple[int, object, object]:
        """``(chunk, state, previous key)`` of the newest usable checkpoint (the corruption
        fallback of resuming): the seed-batched state after chunk ``chunk``, and the key the
        chunk started from (that of checkpoint ``chunk - 1``, or of the initial state; None when
        that checkpoint is gone), from which ``training.evaluation.chunk_keys`` gives the chunk's
        evaluation key. :class:`RunFolderError` when the folder has no checkpoint."""
        ckpt = Checkpointer(self.run_dir / run_folder.CHECKPOINTS,
                            max_to_keep=self.config.train.keep_checkpoints)
        try:
            if ckpt.latest_step() is None:
                raise RunFolderError(f"run folder {self.run_dir} has no checkpoint to {why}")
            ids = seed_ids(self.seeds, self.offset)
            init = self._jit(lambda i: jax.vmap(self.trainer.init)(keys_of(i)), "init")
            start, state, _ = self._restore(ckpt, init, ids)
            previous = None
            if start == 1:  # Trainer.init's key chain: the last of split(key, 5)
                previous = jax.vmap(lambda k: jax.random.split(k, 5)[4])(keys_of(ids))
            elif start - 1 in ckpt.all_steps():
                with contextlib.suppress(Exception):  # a damaged one: no run keys, not an error
                    previous = ckpt.restore(start - 1, like=state)[0].key
        finally:
            ckpt.close()
        return start, state, previous

    @classmethod
    def from_folder(cls, run_dir, **kwargs) -> Run:
        """The run of a run folder as its ``config.json`` records it (config, seeds, offset)."""
        record = run_folder.read_json(Path(run_dir), run_folder.CONFIG)
        if record is None:
            raise RunFolderError(f"run folder {run_dir} has no {run_folder.CONFIG}")
        return cls(Config.from_dict(record["config"]), record["seeds"], Path(run_dir),
                   offset=record.get("offset", 0), **kwargs)

    def _record_latents(self, state, main: bool) -> None:
        """``RUN_DIR/latents.npz``: :meth:`Trainer.record_latents` of every seed of the final
        state (paper, Appendix "Latent Space Visualizations"), one jitted, seed-vmapped call."""
        from hip_jax.report import latents

        trainer = self.trainer
        record = self._jit(jax.vmap(lambda ts: trainer.record_latents(
            ts.agent, jax.random.fold_in(ts.key, LATENTS_KEY))), "latents")(state)
        record = _to_host(record, f"{self.run_dir}/latents")
        if not main:
            return
        tasks = getattr(trainer.env, "tasks", None)  # a DMC multi-task env: one-hot skills
        names = tuple(tasks) if tasks and len(tasks) == trainer.env.task_size > 1 else None
        latents.save_latents(self.run_dir / latents.FILE_NAME, record,
                             seed_ids(self.seeds, self.offset),
                             self.config.agent.task_source, self.config.name,
                             self.config.env.name, names)

