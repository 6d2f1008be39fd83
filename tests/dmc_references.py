"""Independent float64 references for the DMC tests (test_dmc_reference.py,
test_dmc_dynamics.py): TD-MPC2's task rewards written out from their definitions
(nicklashansen/tdmpc2 ``tdmpc2/envs/tasks/``) on a dm_control physics state, and the physics
states both files test from (random-action rollouts and synthetic states)."""

from __future__ import annotations

import numpy as np
from dm_control import suite
from dm_control.suite import ball_in_cup, cheetah, pendulum, walker
from dm_control.utils.rewards import tolerance as tol

INF = float("inf")
N_ROLLOUT, N_SYNTH = 96, 96  # states per domain: from random-action rollouts, and synthetic
STANDARD = {"cheetah": ("run",), "walker": ("stand", "walk", "run"), "ball_in_cup": ("catch",),
            "pendulum": ("swingup",)}  # fmt: skip
MODULES = {"cheetah": cheetah, "walker": walker, "ball_in_cup": ball_in_cup, "pendulum": pendulum}


# ---- independent float64 references of TD-MPC2's tasks, on a dm_control physics -------------
def _z(p, body):
    return p.named.data.xpos[body, "z"]


def _cheetah_ref(p, task):
    speed, torso = p.named.data.sensordata["torso_subtreelinvel"][0], _z(p, "torso")
    angmom = p.named.data.subtree_angmom["torso"][1]

    def stand(foot):
        h = tol((torso + _z(p, foot)) / 2, bounds=(1.2, INF), margin=0.6)
        s = tol(speed, bounds=(-0.5, 0.5), margin=0.5, value_at_margin=0, sigmoid="linear")
        return (5 * h + s) / 6

    def up(foot):
        t = tol(torso, bounds=(1.2, INF), margin=0.6)
        return (3 * tol(_z(p, foot), bounds=(1.2, INF), margin=0.6) + 2 * t) / 5

    def run(foot):
        s = tol(speed, bounds=(6, INF), margin=6, value_at_margin=0, sigmoid="linear")
        return up(foot) * (5 * s + 1) / 6

    def flip(sign, v):
        spin = tol(sign * angmom, bounds=(8, INF), margin=8, value_at_margin=0, sigmoid="linear")
        go = tol(sign * speed, bounds=(v, INF), margin=v, value_at_margin=0, sigmoid="linear")
        return (2 * spin + go) / 3

    feet = (_z(p, "ffoot") + _z(p, "bfoot")) / 2
    lin = dict(value_at_margin=0, sigmoid="linear")
    return {
        "run_backwards": lambda: tol(speed, bounds=(-INF, -8), margin=8, **lin),
        "stand_front": lambda: stand("bfoot"),
        "stand_back": lambda: stand("ffoot"),
        "jump": lambda: (stand("bfoot") + stand("ffoot")) / 2,
        "run_front": lambda: run("bfoot"),
        "run_back": lambda: run("ffoot"),
        "lie_down": lambda: (3 * tol(torso, bounds=(-INF, 0.25), margin=0.25, **lin)
                             + tol(feet, bounds=(-INF, 0.25), margin=0.25, **lin)) / 4,
        "legs_up": lambda: (5 * tol(torso, bounds=(-INF, 0.25), margin=0.125) + up("bfoot")) / 6,
        "flip": lambda: flip(1.0, 10),
        "flip_backwards": lambda: flip(-1.0, 8),
    }[task]()  # fmt: skip


def _walker_ref(p, task):
    h, u = _z(p, "torso"), p.named.data.xmat["torso", "zz"]
    v = p.named.data.sensordata["torso_subtreelinvel"][0]
    feet = (_z(p, "left_foot") + _z(p, "right_foot")) / 2
    thigh = (_z(p, "left_thigh") + _z(p, "right_thigh")) / 2
    legs_up = tol(feet, bounds=(1.1, INF), margin=0.55)
    torso_down = tol(h, bounds=(-INF, 0.08), margin=0.04)
    thigh_down = tol(thigh, bounds=(-INF, 0.08), margin=0.04)
    headstand = (3 * legs_up + 2 * tol(thigh, bounds=(1, INF), margin=0.5)) / 5

    def backwards(s):
        stand = (3 * tol(h, bounds=(1.2, INF), margin=0.6) + (1 + u) / 2) / 4
        move = tol(v, bounds=(-INF, -s), margin=s / 2, value_at_margin=0.5, sigmoid="linear")
        return stand * (5 * move + 1) / 6

    def flip(bounds):
        move = tol(v, bounds=bounds, margin=3, value_at_margin=0.5, sigmoid="linear")
        return headstand * (5 * move + 1) / 6

    return {
        "walk_backwards": lambda: backwards(1),
        "run_backwards": lambda: backwards(8),
        "arabesque": lambda: (3 * tol(h, bounds=(1, INF), margin=0.5)
                              + tol(_z(p, "left_foot"), bounds=(-INF, 0.08), margin=0.5)
                              + tol(_z(p, "right_foot"), bounds=(1, INF), margin=0.5)
                              + (1 - u) / 2) / 6,
        "lie_down": lambda: (3 * torso_down + thigh_down + (1 - u) / 2) / 5,
        "legs_up": lambda: (3 * torso_down + 2 * legs_up + thigh_down + (1 - u) / 2) / 7,
        "headstand": lambda: headstand,
        "flip": lambda: flip((6, INF)),
        "backflip": lambda: flip((-INF, -6)),
    }[task]()  # fmt: skip


def _cup_spin_ref(p):
    to_target = p.named.data.site_xpos["target", ["x", "z"]] - p.named.data.xpos["ball", ["x", "z"]]
    size = p.named.model.site_size["target", [0, 2]] - p.named.model.geom_size["ball", 0]
    in_target = float(np.all(np.abs(to_target) < size))
    speed = np.linalg.norm([abs(p.named.data.qvel["ball_x"]), abs(p.named.data.qvel["ball_z"])])
    lin = dict(value_at_margin=0.5, sigmoid="linear")
    dist_r = tol(np.linalg.norm(to_target), bounds=(0.5, INF), margin=0.25, **lin)
    return (1 - in_target) * (dist_r + 2 * tol(speed, bounds=(6, INF), margin=3, **lin)) / 3


def reference_reward(p, domain, task, dm_task):
    """dm_control's reward (``dm_task``'s domain) for its tasks, the NumPy formula for TD-MPC2's."""
    if task in STANDARD[domain]:
        task_obj = dm_task
        if domain == "walker":  # the walker tasks differ only in move speed
            task_obj = walker.PlanarWalker(move_speed={"stand": 0, "walk": 1, "run": 8}[task])
        return float(task_obj.get_reward(p))
    if domain == "cheetah":
        return float(_cheetah_ref(p, task))
    if domain == "walker":
        return float(_walker_ref(p, task))
    if domain == "ball_in_cup":
        return float(_cup_spin_ref(p))
    return float(tol(np.linalg.norm(p.named.data.qvel["hinge"]), bounds=(9, INF), margin=4.5,
                     value_at_margin=0.5, sigmoid="linear"))  # fmt: skip


def flat(obs):
    return np.concatenate([np.atleast_1d(v).ravel() for v in obs.values()])


def set_state(p, qpos, qvel):
    with p.reset_context():  # mj_resetData, set, then mj_forward (dm_control's after_reset)
        p.data.qpos[:], p.data.qvel[:] = qpos, qvel


# ---- test states ------------------------------------------------------------------------------
def synthetic_states(domain, m, rng, n):
    """Random states spread over what the rewards look at (heights, speeds, spins, poses)."""
    q = np.zeros((n, m.nq))
    v = rng.normal(0.0, 3.0, (n, m.nv))
    limited = m.jnt_limited.astype(bool)
    lo, hi = m.jnt_range[limited].T
    q[:, limited] = rng.uniform(lo, hi, (n, limited.sum()))
    if domain == "cheetah":  # rootx, rootz (torso at 0.7 + rootz), rooty
        q[:, 0], q[:, 1], q[:, 2] = rng.uniform(-5, 5, n), rng.uniform(-0.7, 1.3, n), rng.uniform(
            -np.pi, np.pi, n)  # fmt: skip
        v[:, 0], v[:, 2] = rng.uniform(-15, 15, n), rng.uniform(-25, 25, n)
    elif domain == "walker":  # rootz (torso at 1.3 + rootz), rootx, rooty
        q[:, 0], q[:, 1], q[:, 2] = rng.uniform(-1.3, 0.7, n), rng.uniform(-5, 5, n), rng.uniform(
            -np.pi, np.pi, n)  # fmt: skip
        v[:, 1] = rng.uniform(-12, 12, n)
    elif domain == "ball_in_cup":  # cup (x, z), ball (x, z); half of them near the target
        q[:, :2] = rng.normal(0, 0.1, (n, 2))
        near = q[:, :2] + np.array([0.0, 0.35]) + rng.uniform(-0.04, 0.04, (n, 2))
        wide = rng.uniform([-0.4, -0.1], [0.4, 0.8], (n, 2))
        q[:, 2:] = np.where(np.arange(n)[:, None] % 2 == 0, near, wide)
        v = rng.normal(0.0, 5.0, (n, m.nv))
    else:  # pendulum: a quarter near upright
        q[:, 0] = np.where(np.arange(n) % 4 == 0, rng.uniform(-0.2, 0.2, n),
                           rng.uniform(-np.pi, np.pi, n))  # fmt: skip
        v[:, 0] = rng.uniform(-15, 15, n)
    return q, v


def dm_env(domain, seed=0):
    return suite.load(domain, STANDARD[domain][0], task_kwargs={"random": seed})


def rollout_states(domain, n, seed=1):
    """``n`` (qpos, qvel, qacc_warmstart, next action) of a random-action dm_control rollout."""
    denv, rng = dm_env(domain, seed), np.random.default_rng(seed)
    out = []
    denv.reset()
    for t in range(4 * n):
        a = rng.uniform(-1, 1, denv.physics.model.nu)
        if t % 4 == 3:
            d = denv.physics.data
            out.append((d.qpos.copy(), d.qvel.copy(), d.qacc_warmstart.copy(), a))
        denv.step(a)
    return [np.array(x) for x in zip(*out, strict=True)]
