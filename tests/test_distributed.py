"""The multi-process launch flags: bad combinations are named before JAX is touched (the
launch itself is tested in tests/test_lm_training.py, two processes of two CPU devices)."""

import pytest

from hvla_jax import distributed


def test_no_coordinator_means_one_process(monkeypatch):
    for name in distributed.ENV.values():
        monkeypatch.delenv(name, raising=False)
    assert distributed.initialize() is False
    assert distributed.initialize(None, 1, 0) is False


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((None, 2, 1), "need --coordinator-address"),
        (("node0", 2, 0), "expected HOST:PORT"),
        (("node0:abc", 2, 0), "expected HOST:PORT"),
        (("node0:1234", 0, 0), "at least 1"),
        (("node0:1234", 2, 2), "0 <= id < --num-processes"),
    ],
)
def test_bad_launch_flags_are_named(args, match, monkeypatch):
    for name in distributed.ENV.values():
        monkeypatch.delenv(name, raising=False)
    with pytest.raises(ValueError, match=match):
        distributed.initialize(*args)


def test_environment_fills_the_flags(monkeypatch):
    monkeypatch.delenv("HVLA_COORDINATOR_ADDRESS", raising=False)
    monkeypatch.setenv("HVLA_NUM_PROCESSES", "two")
    with pytest.raises(ValueError, match="HVLA_NUM_PROCESSES='two'"):
        distributed.initialize()
    monkeypatch.setenv("HVLA_NUM_PROCESSES", "2")
    monkeypatch.setenv("HVLA_PROCESS_ID", "1")
    with pytest.raises(ValueError, match="need --coordinator-address"):
        distributed.initialize()
