"""The update's speed options: bfloat16 compute (DreamerV3's mixed precision) and scan unrolling."""

import dataclasses
import functools
import re
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import OBS, TINY, A, K, random_batch

from hip_jax.config import AgentConfig
from hip_jax.model import losses, update
from hip_jax.model.agent import Agent

leaves = jax.tree_util.tree_leaves
BATCH = random_batch(jax.random.PRNGKey(1))
INIT_KEY, UPDATE_KEY = jax.random.PRNGKey(0), jax.random.PRNGKey(3)


def agent(**kw) -> Agent:
    return Agent(dataclasses.replace(TINY, **kw), OBS, A, K)


@functools.cache
def updated(cfg: AgentConfig):
    """(initial state, state after one jitted update, metrics) on the shared batch and keys."""
    ag = Agent(cfg, OBS, A, K)
    state = ag.init(INIT_KEY)
    new, metrics = jax.jit(functools.partial(update.update_step, ag))(state, BATCH, UPDATE_KEY)
    return state, new, {k: float(v) for k, v in metrics.items()}


def dtypes(tree) -> set[str]:
    return {str(x.dtype) for x in leaves(tree)}


def test_bfloat16_keeps_parameters_optimiser_state_and_losses_float32():
    f32 = updated(dataclasses.replace(TINY, compute_dtype="float32"))
    bf16 = updated(dataclasses.replace(TINY, compute_dtype="bfloat16"))
    # same float32 initial parameters: the comparison below is on the same model
    for a, b in zip(leaves(f32[0]), leaves(bf16[0]), strict=True):
        np.testing.assert_array_equal(a, b)
    state, new, metrics = bf16
    for tree in (state, new):
        assert dtypes(tree) == {"float32", "int32"}  # int32: the update count only
    assert all(np.isfinite(v) for v in metrics.values()), metrics
    assert set(metrics) == set(f32[2])
    # one update from the same parameters, batch and keys: bfloat16 matmuls move the world-model
    # loss by rounding only (measured 0.06% on this batch)
    for name in ("model_loss", "obs_loss", "kl"):
        np.testing.assert_allclose(metrics[name], f32[2][name], rtol=0.03, err_msg=name)


def test_bfloat16_gradients_distributions_and_carried_state_are_float32():
    ag = agent(compute_dtype="bfloat16")
    state = ag.init(INIT_KEY)
    wm_loss = lambda p: losses.world_model_loss(ag, p, BATCH, UPDATE_KEY)
    # shapes and dtypes only (no compilation)
    loss, (post, task, metrics) = jax.eval_shape(wm_loss, state.wm_params)
    assert loss.dtype == jnp.float32
    assert dtypes(post) == dtypes(task) == dtypes(metrics) == {"float32"}
    grads = jax.eval_shape(jax.grad(lambda p: wm_loss(p)[0]), state.wm_params)
    assert dtypes(grads) == {"float32"}
    mean, var = jax.eval_shape(ag.infer_task, state.wm_params, BATCH.context)
    assert mean.dtype == var.dtype == jnp.float32
    flat = lambda x: x.reshape((-1,) + x.shape[2:])
    actor_loss = lambda p, post, task: losses.actor_loss(
        p, state.wm_params, state.target_params, jax.tree_util.tree_map(flat, post), flat(task),
        UPDATE_KEY, cfg=ag.cfg, model=ag.model, actor=ag.actor, critic=ag.critic)
    a_loss, aux = jax.eval_shape(actor_loss, state.actor_params, post, task)
    assert a_loss.dtype == jnp.float32 and dtypes(aux) == {"float32"}
    a_grads = jax.eval_shape(jax.grad(lambda *a: actor_loss(*a)[0]), state.actor_params, post,
                             task)
    assert dtypes(a_grads) == {"float32"}
    mean_a, std_a = jax.eval_shape(ag.actor.apply, state.actor_params, aux.feat, aux.task)
    assert mean_a.dtype == std_a.dtype == jnp.float32


@pytest.mark.parametrize("compute_dtype", ["float32", "bfloat16"])
def test_bfloat16_matmuls_appear_in_the_lowered_update_only_when_asked(compute_dtype):
    ag = agent(compute_dtype=compute_dtype)
    state = ag.init(INIT_KEY)
    step = functools.partial(update.update_step, ag)
    text = jax.jit(step).lower(state, BATCH, UPDATE_KEY).as_text()
    bf16_dots = re.findall(r"dot_general[^\n]*xbf16>[^\n]*->[^\n]*xbf16>", text)
    if compute_dtype == "bfloat16":
        assert len(bf16_dots) > 10  # every layer, forward and backward
    else:
        assert "bf16" not in text and not bf16_dots


def scan_params(jaxpr) -> list[dict]:
    """The params of every ``scan`` in a (closed) jaxpr, nested ones included."""
    jaxpr = getattr(jaxpr, "jaxpr", jaxpr)
    found = []
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "scan":
            found.append(eqn.params)
        for value in eqn.params.values():
            for sub in value if isinstance(value, (tuple, list)) else (value,):
                if hasattr(sub, "eqns") or hasattr(getattr(sub, "jaxpr", None), "eqns"):
                    found += scan_params(sub)
    return found


def test_unroll_reaches_every_scan_of_the_update_and_keeps_the_metrics():
    cfg1 = dataclasses.replace(TINY, unroll=1)
    cfg3 = dataclasses.replace(TINY, unroll=3)  # divides neither seq_len 16 nor horizon 5
    for cfg in (cfg1, cfg3):
        ag = Agent(cfg, OBS, A, K)
        step = functools.partial(update.update_step, ag)
        jaxpr = jax.make_jaxpr(step)(ag.init(INIT_KEY), BATCH, UPDATE_KEY)
        scans = scan_params(jaxpr)
        # filtering, imagination, lambda-returns (reverse) and their transposes
        assert len(scans) >= 6 and any(p["reverse"] for p in scans)
        assert {p["unroll"] for p in scans} == {cfg.unroll}
    _, new1, m1 = updated(cfg1)
    _, new3, m3 = updated(cfg3)
    assert set(m1) == set(m3)
    for name in m1:
        np.testing.assert_allclose(m3[name], m1[name], rtol=1e-4, atol=1e-6, err_msg=name)
    for a, b in zip(leaves(new1), leaves(new3), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("field,value,allowed", [
    ("compute_dtype", "fp16", "'bfloat16'"), ("compute_dtype", "float16", "'float32'"),
    ("unroll", 0, ">= 1"), ("unroll", 2.0, ">= 1"), ("unroll", True, ">= 1"),
])
def test_config_rejects_bad_speed_options(field, value, allowed):
    with pytest.raises(ValueError, match=f"AgentConfig.{field}=") as err:
        dataclasses.replace(TINY, **{field: value})
    assert repr(value) in str(err.value) and allowed in str(err.value)
    assert AgentConfig().compute_dtype == "float32" and AgentConfig().unroll == 1


def test_command_line_rejects_a_bad_compute_dtype_with_code_2():
    out = subprocess.run(
        [sys.executable, "-m", "hip_jax.run", "--exp", "halfcheetah",
         "agent.compute_dtype=fp16"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, (out.stdout, out.stderr)
    assert "compute_dtype='fp16'" in out.stderr and "bfloat16" in out.stderr
