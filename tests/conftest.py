"""Shared test fixtures: small plausible motion built in the tests, no files from outside."""

from __future__ import annotations

import os
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MPLBACKEND", "Agg")
# before anything imports mujoco (its import picks the GL backend): headless rendering
os.environ.setdefault("MUJOCO_GL", "egl")
# One persistent XLA compilation cache per test session, shared by the xdist workers and the
# CLI subprocesses the tests start (many compile the same tiny programs again): a fresh folder
# per run, so nothing outlives it.
os.environ.setdefault(
    "JAX_COMPILATION_CACHE_DIR",
    os.path.join(
        tempfile.gettempdir(),
        f"hvla_jax_test_cache_{os.environ.get('PYTEST_XDIST_TESTRUNUID', os.getpid())}",
    ),
)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
# The suite is bound by XLA:CPU compile time, so the tests compile with
# - XLA:CPU's older loop emitters, faster to compile than its default fusion emitters
#   (tests/test_controller.py with tests/test_tracking_env.py: 740 s against 827 s, 2-core CPU,
#   2026-12-18);
# - LLVM optimisation level 1 instead of 2: the README's test command took 816 s against
#   1,108 s at level 2 (2-core CPU, 2026-12-20). Level 0 took 493 s but is not safe: one test's
#   gradient came out inf. The gradient of ``jnp.max`` finds the maximum's place by comparing
#   values for equality, and at level 0 the values compared were rounded differently (with the
#   maximum taken by argmax and gather, that gradient was finite).
# The suite passed with each setting it uses on those days. HVLA_TEST_XLA_DEFAULTS=1 runs the
# tests with XLA's defaults instead.
if os.environ.get("HVLA_TEST_XLA_DEFAULTS") != "1":
    os.environ["XLA_FLAGS"] = " ".join(
        f
        for f in (
            os.environ.get("XLA_FLAGS", ""),
            "--xla_cpu_use_fusion_emitters=false",
            "--xla_backend_optimization_level=1",
        )
        if f
    )

import numpy as np
import pytest


def xla_flags_with_devices(devices: int) -> str:
    """XLA_FLAGS for a test's subprocess: the tests' flags (above) and ``devices`` CPU devices."""
    return f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={devices}"


# With `-n 2 --dist loadfile` each test file runs whole on one worker, and a worker takes the
# next file when it is almost done. Started longest first (seconds of test time in the
# README's command on the 2-core CPU, 2026-12-18: controller 819, tokenizer 478, vision model
# 473, vision CLI 416, ...), the two workers finish close together instead of one waiting on
# a long file picked up last. The rest follow in collection order.
LONGEST_FIRST = (
    "test_controller.py", "test_tokenizer.py", "test_vision_model.py", "test_vision_cli.py",
    "test_lm_cli.py", "test_lm_training.py", "test_robot.py", "test_evaluator.py",
    "test_tracking_env.py", "test_shipped.py", "test_lm_model.py", "test_notebook.py",
)  # fmt: skip


def pytest_configure(config):
    # pytest-xdist orders the files by their number of tests unless told not to
    if hasattr(config.option, "loadscopereorder"):
        config.option.loadscopereorder = False


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: in-file order kept


# A standing pose facing +x (y is the subject's left), metres, z up, in skeleton order.
REST_POSE = np.array(
    [
        [0.00, 0.00, 0.95],  # pelvis
        [0.00, 0.09, 0.90],  # left_hip
        [0.02, 0.10, 0.50],  # left_knee
        [0.00, 0.10, 0.08],  # left_ankle
        [0.00, -0.09, 0.90],  # right_hip
        [0.02, -0.10, 0.50],  # right_knee
        [0.00, -0.10, 0.08],  # right_ankle
        [0.00, 0.00, 1.30],  # spine
        [0.01, 0.00, 1.62],  # head
        [0.00, 0.18, 1.42],  # left_shoulder
        [0.00, 0.20, 1.14],  # left_elbow
        [0.02, 0.21, 0.88],  # left_wrist
        [0.00, -0.18, 1.42],  # right_shoulder
        [0.00, -0.20, 1.14],  # right_elbow
        [0.02, -0.21, 0.88],  # right_wrist
    ],
    dtype=np.float32,
)


def turning_walk(num_frames: int = 120, fps: float = 20.0, start_yaw: float = 0.7) -> np.ndarray:
    """A body that moves along a curve while turning to face its direction of travel, with
    arm swing and a little bob: [T, 15, 3], starting away from the origin."""
    t = np.arange(num_frames) / fps
    yaw = start_yaw + 0.6 * t  # turns left at 0.6 rad/s
    speed = 1.2
    # integrate the heading to get a path
    x = 1.5 + np.cumsum(speed * np.cos(yaw)) / fps
    y = -2.0 + np.cumsum(speed * np.sin(yaw)) / fps
    pose = np.repeat(REST_POSE[None], num_frames, 0).copy()
    swing = 0.25 * np.sin(2 * np.pi * 1.0 * t)
    pose[:, 11, 0] += swing  # left wrist forward/back
    pose[:, 14, 0] -= swing
    pose[:, 3, 0] += 0.3 * np.sin(2 * np.pi * 1.0 * t + np.pi)
    pose[:, 6, 0] += 0.3 * np.sin(2 * np.pi * 1.0 * t)
    pose[:, :, 2] += 0.02 * np.sin(4 * np.pi * t)[:, None] * (pose[:, :, 2] > 0.3)
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    px, py = pose[..., 0].copy(), pose[..., 1].copy()
    pose[..., 0] = c * px - s * py + x[:, None]
    pose[..., 1] = s * px + c * py + y[:, None]
    return pose.astype(np.float32)


@pytest.fixture
def walk_joints() -> np.ndarray:
    return turning_walk()
