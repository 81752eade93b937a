"""Review fixes of the instruction tasks and their token datasets."""

import json
import os

import numpy as np
import pytest

from hvla_jax import tasks
from hvla_jax.clip import canonicalize, rotate_z
from hvla_jax.errors import MotionDataError


def _turning_walk(frames=80, turn_at=40):
    """A rigid body that walks along its facing direction and turns 90 degrees left midway."""
    rng = np.random.default_rng(0)
    body = rng.normal(scale=0.2, size=(15, 3))
    body[:, 2] += 1.0
    body[[1, 9], :2], body[[4, 12], :2] = (0.0, 0.15), (0.0, -0.15)  # left hip/shoulder at +y
    yaw = np.where(np.arange(frames) < turn_at, 0.0, np.pi / 2)
    step = 0.05 * np.stack([np.cos(yaw), np.sin(yaw), np.zeros(frames)], -1)
    pos = np.cumsum(step, 0) - step[0]
    joints = rotate_z(np.broadcast_to(body, (frames, 15, 3)), yaw[:, None]) + pos[:, None]
    return canonicalize(joints)


def test_crop_tracks_are_in_the_crops_own_frame():
    # the tokens are heading-invariant, so a crop's motion decodes facing +x from the origin:
    # its tracks must be those of the crop's frames canonicalised, not the whole clip's axes
    joints = _turning_walk()
    clip = tasks.make_task_clip(np.zeros((20, 5), np.int32), joints, 20.0)
    for start, steps in ((12, 8), (5, 10), (0, 20)):
        c = tasks.crop(clip, start, steps)
        sub = canonicalize(joints[start * 4 : (start + steps) * 4])
        np.testing.assert_allclose(c.tracks, tasks.compute_tracks(sub, 4), atol=1e-4)
        h = np.angle(np.exp(1j * (c.headings - tasks.compute_headings(sub, 4))))
        np.testing.assert_allclose(h, 0.0, atol=1e-4)
    # after the turn the crop's root goes forward (+x), as its tokens' decoded motion does
    c = tasks.crop(clip, 12, 8)
    assert c.tracks[0, -1, 0] > 1.0 and abs(c.tracks[0, -1, 1]) < 1e-3


def _write(path, with_headings=True, headings_len=None):
    from data_pipelines.instructions import FORMAT_VERSION
    from hvla_jax.text_tokenizer import TextTokenizer

    os.makedirs(path, exist_ok=True)
    joints = _turning_walk()
    clip = tasks.make_task_clip(np.zeros((20, 5), np.int32), joints, 20.0)
    np.save(os.path.join(path, "tokens.npy"), clip.tokens.astype(np.int16))
    np.save(os.path.join(path, "tracks.npy"), np.moveaxis(clip.tracks, 0, 1))
    if with_headings:
        np.save(os.path.join(path, "headings.npy"), clip.headings[:headings_len])
    row = {"offset": 0, "steps": 20, "num_frames": 80, "fps": 20.0, "captions": [],
           "quality": "synthetic", "source_id": "c0", "meta": {}}  # fmt: skip
    with open(os.path.join(path, "clips.jsonl"), "w") as f:
        f.write(json.dumps(row) + "\n")
    with open(os.path.join(path, "text_tokenizer.json"), "w") as f:
        f.write(TextTokenizer.train(tasks.corpus_texts()).to_json())
    info = {"format_version": FORMAT_VERSION, "num_codes": 64, "num_parts": 5,
            "frames_per_token": 4}  # fmt: skip
    with open(os.path.join(path, "info.json"), "w") as f:
        json.dump(info, f)
    return clip


def test_token_dataset_clips_carry_headings_for_crops(tmp_path):
    from data_pipelines.instructions import TokenDataset

    clip = _write(tmp_path / "tok")
    data = TokenDataset(tmp_path / "tok")
    got = data.clip(0)
    np.testing.assert_allclose(got.headings, clip.headings)
    np.testing.assert_allclose(tasks.crop(got, 12, 8).tracks, tasks.crop(clip, 12, 8).tracks)

    _write(tmp_path / "old", with_headings=False)
    with pytest.warns(UserWarning, match="headings.npy"):
        old = TokenDataset(tmp_path / "old")
    assert old.clip(0).headings is None

    _write(tmp_path / "bad", headings_len=5)
    with pytest.raises(MotionDataError, match="headings.npy.*token steps"):
        TokenDataset(tmp_path / "bad")
