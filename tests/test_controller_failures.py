"""experiments/controller_failures_by_family.py: the per-family table of a rollout."""

import types

import numpy as np

from experiments.controller_failures_by_family import by_family


def test_by_family_counts_terminations_per_family():
    N, L, fps = 3, 10, 50.0
    rng = np.random.default_rng(0)
    target = rng.normal(size=(N, L, 15, 3)).astype(np.float32)
    kp = target.copy()
    kp[2] += 0.01  # clip 2 tracks 10 mm off on every axis
    flags = np.zeros((N, L), bool)
    fall, lost = flags.copy(), flags.copy()
    fall[0, 4] = True  # clip 0 falls at frame 4
    lost[2, 7] = True  # clip 2 loses track at frame 7
    fall[2, 8] = True  # and falls after it: the termination was lost track
    rollout = {
        "keypoints": kp,
        "clips": np.arange(N),
        "lengths": np.array([10, 8, 10]),
        "fall": fall,
        "lost": lost,
        "nan": flags.copy(),
    }
    refs = types.SimpleNamespace(keypoints=target)
    ids = np.array([40, 41, 42])
    rows, clips = by_family(rollout, refs, ids, {40: "run", 41: "run", 42: "wave"}, fps)
    assert set(rows) == {"run", "wave"}
    assert (rows["run"]["clips"], rows["run"]["no_fall"]) == (2, 1)
    assert (rows["wave"]["clips"], rows["wave"]["no_fall"]) == (1, 0)
    # run: clip 0 tracked 4 of 10 frames, clip 1 all 8; wave: 7 of 10
    assert np.isclose(rows["run"]["tracked_fraction"], 12 / 18)
    assert np.isclose(rows["wave"]["tracked_fraction"], 0.7)
    assert np.isclose(rows["run"]["mpjpe_mm"], 0.0, atol=1e-3)
    assert np.isclose(rows["wave"]["mpjpe_mm"], 10 * np.sqrt(3), rtol=1e-4)
    assert np.isclose(rows["run"]["mean_seconds_to_termination"], 4 / fps)
    assert [(c["clip"], c["terminated_at"], c["why"]) for c in clips] == [
        (40, 4, "fall"), (41, None, None), (42, 7, "lost track"),
    ]  # fmt: skip


def test_foot_skate_is_the_planted_ankles_horizontal_speed():
    from experiments.controller_failures_by_family import foot_skate
    from hvla_jax import skeleton

    fps, L = 50.0, 50
    kp = np.zeros((L, 15, 3), np.float32)
    t = np.arange(L) / fps
    left, right = skeleton.FEET
    kp[:, left, 0] = 0.3 * t  # planted (at its lowest height) and sliding at 0.3 m/s
    kp[:, right, 2] = 0.1 + 0.1 * ((np.arange(L) // 20) % 2)  # above the contact height
    # in 0.1 s steps: only the left ankle is planted, for 9 steps at 0.3 m/s
    assert np.isclose(foot_skate(kp, L, fps), 0.3, rtol=1e-4)
    kp[:, right, 2] = 0.01 * ((np.arange(L) // 20) % 2)  # planted too, at rest: 9 more steps
    assert np.isclose(foot_skate(kp, L, fps), 0.3 * 9 / 18, rtol=1e-4)
    kp[:, left, 0] = 0.0
    assert foot_skate(kp, L, fps) == 0.0
