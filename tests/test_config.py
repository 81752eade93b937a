import dataclasses
import json

import pytest

from hvla_jax import config as cfg


def test_config_is_frozen_hashable_and_round_trips():
    c = cfg.Config()
    hash(c)
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.data.fps = 30.0
    again = cfg.from_dict(cfg.Config, json.loads(cfg.to_json(c)))
    assert again == c


def test_override():
    c = cfg.override(cfg.Config(), ["data.fps=30", "synth.num_clips=10", "data.canonicalize=false"])
    assert c.data.fps == 30.0 and isinstance(c.data.fps, float)
    assert c.synth.num_clips == 10 and c.data.canonicalize is False
    with pytest.raises(ValueError, match="no field 'fsp'"):
        cfg.override(c, ["data.fsp=3"])
    with pytest.raises(ValueError, match="expected int"):
        cfg.override(c, ["synth.num_clips=many"])
    # Python's spelling
    assert cfg.override(c, ["data.canonicalize=True"]).data.canonicalize is True
    with pytest.raises(ValueError, match="expected bool, got 'yes'"):
        cfg.override(c, ["data.canonicalize=yes"])
    with pytest.raises(ValueError, match="FIELD=VALUE"):
        cfg.override(c, ["data.fps"])
    with pytest.raises(ValueError, match="unknown fields"):
        cfg.from_dict(cfg.DataConfig, {"fps": 20.0, "bogus": 1})


def test_a_field_added_since_a_checkpoint_is_no_difference_at_its_default():
    from hvla_jax.checkpoint import config_diff

    defaults = {"tokenizer": {"num_codes": 1024, "position_weight": 0.0}}
    old = {"tokenizer": {"num_codes": 32}}  # written before position_weight existed
    assert config_diff(old, {"tokenizer": {"num_codes": 32, "position_weight": 0.0}},
                       defaults=defaults) == []  # fmt: skip
    assert config_diff(old, {"tokenizer": {"num_codes": 32, "position_weight": 1.0}},
                       defaults=defaults) == [
        "tokenizer.position_weight: checkpoint 0.0 (made before the field existed), this run 1.0"
    ]  # fmt: skip
    assert config_diff(old, {"tokenizer": {"num_codes": 64, "position_weight": 0.0}},
                       defaults=defaults) == ["tokenizer.num_codes: checkpoint 32, this run 64"]  # fmt: skip
    # one path written two ways is the same path; another path, or a non-path string, differs
    runs = {"motions": {"source": "./data/synth10k/"}, "lm_train": {"init": "scratch"}}
    assert config_diff(runs, {"motions": {"source": "data/synth10k"},
                              "lm_train": {"init": "scratch"}}) == []  # fmt: skip
    assert config_diff(runs, {"motions": {"source": "data/synth20k"},
                              "lm_train": {"init": "smollm2"}}) == [
        "lm_train.init: checkpoint 'scratch', this run 'smollm2'",
        "motions.source: checkpoint './data/synth10k/', this run 'data/synth20k'",
    ]  # fmt: skip
    # without defaults every missing field counts
    assert config_diff(old, {"tokenizer": {"num_codes": 32, "position_weight": 0.0}}) == [
        "tokenizer.position_weight (only in this run)"
    ]


def test_tokenizer_config_refuses_out_of_range_fields():
    """Every TokenizerConfig field that would silently train a broken codebook is refused,
    named: an EMA decay of 1 never moves a code, a negative dead threshold restarts none."""
    import dataclasses

    import pytest

    from hvla_jax.config import TokenizerConfig

    TokenizerConfig().validate()
    for field, value, why in [
        ("ema_decay", 1.0, r"tokenizer.ema_decay: expected in \(0, 1\)"),
        ("ema_decay", 0.0, r"tokenizer.ema_decay: expected in \(0, 1\)"),
        ("dead_threshold", -0.1, "tokenizer.dead_threshold: expected a finite value >= 0"),
        ("commitment", float("nan"), "tokenizer.commitment: expected a finite value >= 0"),
        ("velocity_weight", -1.0, "tokenizer.velocity_weight"),
        ("position_weight", float("inf"), "tokenizer.position_weight"),
        ("heading_weight", -0.5, "tokenizer.heading_weight"),
        ("drift_weight", float("nan"), "tokenizer.drift_weight"),
        ("dilation_growth", 0, "tokenizer.dilation_growth: expected >= 1"),
        ("whole_body_codes", -5, "tokenizer.whole_body_codes: expected >= 0"),
        ("stream_impl", "scan", "tokenizer.stream_impl: expected 'vmap' or 'einsum'"),
    ]:
        with pytest.raises(ValueError, match=why):
            dataclasses.replace(TokenizerConfig(), **{field: value}).validate()
