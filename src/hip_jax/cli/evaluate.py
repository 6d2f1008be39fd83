"""``python -m hip_jax.evaluate RUN_DIR [--tasks SPEC] [--episodes N] [--seeds 0,1] [--out DIR]``:
a trained agent on tasks of one's choosing, from its newest usable checkpoint (the corruption
fallback of resuming); nothing is trained.

    python -m hip_jax.evaluate runs/halfcheetah_target_velocity_pair_inter/hip-smoke \\
        --tasks target_velocity=0:3:7 --episodes 4
    python -m hip_jax.evaluate sweeps/cheetah_4-paper            # every agent, its fixed set

RUN_DIR is a run folder or a sweep folder (every run folder in it, one shared picture).
``--tasks`` (:mod:`hip_jax.training.evaluation`): ``family=low:high:n``, ``family=v1,v2`` or
``fixed`` (default: the run's fixed evaluation set, with the keys of the run's own evaluation
at that checkpoint where the checkpoint before it is kept, so the returns are those its last
``metrics.jsonl`` evaluation logged). Writes ``evaluation/`` (``evaluation.csv``,
``evaluation.md``, ``task_response.png``; :mod:`hip_jax.report.evaluation`) into RUN_DIR, or
``--out``. ``--video`` also renders one clip per agent and task and a side-by-side clip
(:mod:`hip_jax.report.video`) into ``evaluation/videos/``. A bad folder, a folder without a
checkpoint, a bad ``--tasks`` family or range, bad ``--seeds``, or ``--video`` on a machine
without an OpenGL backend prints ``error: ...`` and exits with code 2 before anything compiles.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from hip_jax import run_folder
from hip_jax.cli.args import parse
from hip_jax.report.video import RenderError

OUT = "evaluation"


def _run_dirs(folder: Path) -> list[Path]:
    if not folder.is_dir():
        raise ValueError(f"{folder} is not a folder")
    if (folder / run_folder.CONFIG).is_file():
        return [folder]
    found = sorted(p for p in folder.iterdir() if (p / run_folder.CONFIG).is_file())
    if not found:
        raise ValueError(f"{folder} is neither a run folder (no {run_folder.CONFIG}) nor a sweep "
                         "folder of run folders")
    return found


def _seeds(text: str | None, run) -> list[int]:
    ids = list(range(run.offset, run.offset + run.seeds))
    if text is None:
        return list(range(len(ids)))
    try:
        wanted = [int(x) for x in text.split(",") if x]
    except ValueError:
        wanted = None
    if not wanted or any(w not in ids for w in wanted):
        raise ValueError(f"--seeds {text!r} is invalid for {run.run_dir}: allowed a comma list "
                         f"of its seeds {ids}")
    return [ids.index(w) for w in wanted]


def prepare(run_dir: Path, tasks_spec: str | None, seeds: str | None):
    """The run, its tasks and seed positions, checked before anything compiles."""
    from hip_jax.runs.runner import Run
    from hip_jax.training.evaluation import parse_tasks

    run = Run.from_folder(run_dir, progress=False)
    steps = [p for p in (run_dir / run_folder.CHECKPOINTS).glob("*") if p.name.isdigit()]
    if not steps:
        raise ValueError(f"run folder {run_dir} has no checkpoint to evaluate")
    return run, parse_tasks(tasks_spec, run.trainer.env), _seeds(seeds, run)


def evaluate(run, tasks, positions: list[int], per_task: int, video: bool = False):
    """One run folder's :class:`~hip_jax.report.evaluation.AgentEpisodes`, and whether the fixed
    set got the run's own evaluation keys."""
    import jax
    import numpy as np

    from hip_jax.report.evaluation import AgentEpisodes
    from hip_jax.training import evaluation

    chunk, state, previous = run.restore_latest("evaluate")
    trainer = run.trainer
    if tasks.family is None and previous is not None:
        active = int(np.asarray(trainer.active_epochs(chunk - 1)).sum())
        keys = jax.vmap(lambda k: evaluation.chunk_keys(k, active)[1])(previous)
        own_keys = True
    else:
        keys = jax.vmap(lambda k: jax.random.fold_in(k, evaluation.EVALUATE_FOLD))(state.key)
        own_keys = False
    pick = np.asarray(positions)
    agents = jax.tree_util.tree_map(lambda x: x[pick], state.agent)
    out = jax.jit(jax.vmap(lambda a, k: evaluation.episodes(trainer, a, k, tasks, per_task,
                                                            video)))(agents, keys[pick])
    values = {k: np.asarray(v) for k, v in out.items()}
    if tasks.family is None:
        labels = [trainer.env.task_label(t) or "all" for t in values["task"][0]]
        commanded = [_target(trainer.env, t) for t in values["task"][0]]
    else:
        labels = [tasks.label(i) for i in range(len(tasks.values)) for _ in range(per_task)]
        commanded = [v if tasks.family != "skill" else float("nan")
                     for v in tasks.values for _ in range(per_task)]
    ids = [run.offset + p for p in positions]
    agent = {"inferred": "hip", "none": "vanilla", "oracle": "oracle"}[
        run.config.agent.task_source]
    return AgentEpisodes(agent, tuple(ids), tuple(labels), tuple(commanded), values), own_keys


def videos(runs, results, folder: Path) -> list[Path]:
    """One clip per agent and task (its first seed's first episode of the task) and a
    side-by-side clip (agents in rows, tasks in columns), under ``folder/videos/``."""
    from hip_jax.report import video

    out = folder / "videos"
    out.mkdir(parents=True, exist_ok=True)
    written, grid = [], []
    for run, res in zip(runs, results, strict=True):
        env, row = run.trainer.env, []
        rate = video.fps(env, run.config.env.action_repeat)
        for task in dict.fromkeys(res.labels):
            frames = video.render_episode(env.mj_model, res.values, 0, res.labels.index(task),
                                          run.config.env.action_repeat,
                                          f"{res.agent} seed {res.seeds[0]} {task}")
            row.append(frames)
            name = f"{res.agent}_{task}".replace("=", "").replace(" ", "_").replace(",", "")
            written += video.save(frames, out / name, rate)
        grid.append(row)
    first = runs[0]
    written += video.save(video.grid(grid), out / "side_by_side",
                          video.fps(first.trainer.env, first.config.env.action_repeat))
    return written


def _target(env, task) -> float:
    """The commanded target velocity of a fixed-set episode (NaN for other tasks)."""
    where = getattr(getattr(env, "perturbations", None), "task_slices", {}).get("target_velocity")
    return float(task[where][0]) if where is not None else float("nan")


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hip_jax.evaluate",
                                description="Evaluate trained agents on chosen tasks from their "
                                            "newest checkpoint.")
    p.add_argument("run_dir", help="a run folder, or a sweep folder of run folders")
    p.add_argument("--tasks", default=None,
                   help="family=low:high:n, family=v1,v2,... or fixed (default)")
    p.add_argument("--episodes", type=int, default=4, help="episodes per task of a grid")
    p.add_argument("--seeds", default=None, help="comma list of seed ids (default: all)")
    p.add_argument("--out", default=None, help=f"output folder (default RUN_DIR/{OUT})")
    p.add_argument("--video", action="store_true",
                   help="also render one clip per agent and task, and a side-by-side clip")
    args = parse(p, argv)
    folder = Path(args.run_dir)
    try:
        if args.episodes < 1:
            raise ValueError(f"--episodes={args.episodes} is invalid: allowed an integer >= 1")
        prepared = [prepare(d, args.tasks, args.seeds) for d in _run_dirs(folder)]
        if args.video:  # an OpenGL backend, checked before anything compiles
            from hip_jax.report import video

            video.renderer(prepared[0][0].trainer.env.mj_model, 16, 16).close()
    except (ValueError, run_folder.RunFolderError, RenderError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    import hip_jax
    from hip_jax.report import evaluation as report

    hip_jax.enable_compilation_cache()
    results = []
    for run, tasks, positions in prepared:
        episodes, own = evaluate(run, tasks, positions, args.episodes, args.video)
        keys = "the run's own evaluation keys" if own else "keys folded from the checkpoint's"
        print(f"{run.run_dir}: {len(positions)} seeds x {len(episodes.labels)} episodes ({keys})")
        results.append(episodes)
    out = report.write(results, args.out or folder / OUT, title=prepared[0][0].config.name)
    if args.video:
        clips = videos([p[0] for p in prepared], results, out)
        print(f"wrote {len(clips)} video files in {out / 'videos'}")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
