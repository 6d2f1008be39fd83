"""hip_jax.config: the defaults follow the paper and Dreamer v1; bad values are rejected on
construction, naming the field and what is allowed."""

import pytest
from conftest import tiny

from hip_jax.config import AgentConfig


def test_config_defaults_follow_the_paper_and_dreamer_v1():
    c = AgentConfig.preset("paper")
    assert c == AgentConfig()
    assert (c.task_source, c.latent_task_size, c.set_encoder_units, c.context_size) == (
        "inferred", 20, 240, 20)
    assert (c.deter_size, c.stoch_size, c.hidden_size, c.min_std, c.units) == (200, 30, 200, 0.1,
                                                                              400)
    assert (c.reward_layers, c.value_layers, c.actor_layers) == (2, 3, 4)
    assert (c.model_lr, c.actor_lr, c.value_lr, c.grad_clip) == (6e-4, 8e-5, 8e-5, 100.0)
    assert (c.free_nats, c.kl_balance, c.discount, c.lambda_, c.horizon) == (3.0, 0.8, 0.99,
                                                                             0.95, 15)
    assert (c.batch_size, c.seq_len, c.target_update, c.target_tau, c.target_period) == (
        50, 50, "soft", 0.05, 100)
    assert (c.task_forgetting, c.context_padding, c.expl_noise) == (1.0, "mask", 0.3)
    assert (c.pcont, c.pcont_scale, c.pcont_layers) == (False, 10.0, 3)  # Dreamer v1's pcont
    assert hash(c) == hash(AgentConfig())
    t = AgentConfig.preset("tiny", task_source="none")
    assert t.task_source == "none" and t.deter_size < c.deter_size


@pytest.mark.parametrize("field,value,allowed", [
    ("task_source", "latent", "inferred"), ("context_padding", "pad", "mask"),
    ("target_update", "polyak", "soft"), ("task_forgetting", 0.0, "(0, 1]"),
    ("task_forgetting", 1.2, "(0, 1]"), ("kl_balance", 1.5, "[0, 1]"),
    ("horizon", 0, ">= 1"), ("context_size", 2.5, ">= 1"), ("model_lr", -1.0, "> 0"),
    ("free_nats", float("nan"), ">= 0"), ("pcont", "yes", "true or false"),
    ("pcont_scale", -1.0, ">= 0"), ("pcont_layers", -1, ">= 0"),
])
def test_config_rejects_bad_values(field, value, allowed):
    with pytest.raises(ValueError, match=field) as err:
        tiny(**{field: value})
    assert repr(value) in str(err.value) and allowed in str(err.value)


def test_keep_checkpoints_keeps_one_to_fall_back_to():
    """A damaged latest checkpoint falls back to the one before: at least two are kept."""
    from hip_jax.config import TrainConfig

    assert TrainConfig().keep_checkpoints == 3 and TrainConfig(keep_checkpoints=2)
    with pytest.raises(ValueError, match=r"keep_checkpoints=1 is invalid: allowed an integer >= 2"):
        TrainConfig(keep_checkpoints=1)


def test_video_every_is_off_by_default_and_written_only_when_set():
    """config.json of a run without clips is the one written before the option existed (its
    folders resume); a bad value names the field."""
    from hip_jax.config import Config, TrainConfig

    assert "video_every" not in Config().to_dict()["train"]
    on = Config(train=TrainConfig(video_every=3))
    assert on.to_dict()["train"]["video_every"] == 3
    assert Config.from_dict(on.to_dict()) == on and Config.from_dict(Config().to_dict()) == Config()
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match=r"TrainConfig.video_every=.* is invalid: allowed"):
            TrainConfig(video_every=bad)
