"""The decoder's look-ahead (how many frames at the end of a prefix decode later tokens still
change) and streamed decoding with it: the streamed frames are the full decode's; and the
streamed tracking's clock (the first control step's time)."""

from __future__ import annotations

import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hvla_jax.config import TokenizerConfig
from hvla_jax.lm.generation import decoder_lookahead_frames, stream_joints
from hvla_jax.tokenizer import api
from hvla_jax.tokenizer.training import make_model, stream_width

SHIPPED = os.path.join(os.path.dirname(__file__), "..", "hvla_jax", "assets", "models", "tokenizer")


def _random_tokenizer(cfg: TokenizerConfig, seed: int = 0) -> api.MotionTokenizer:
    k_params, k_codes = jax.random.split(jax.random.PRNGKey(seed))
    x = jnp.zeros((cfg.num_streams, 1, 4 * cfg.frames_per_token, stream_width(cfg)))
    params = make_model(cfg).init(k_params, x)["params"]
    codebook = jax.random.normal(k_codes, (cfg.num_streams, cfg.codebook_size, cfg.code_dim))
    return api.MotionTokenizer(params=params, codebook=codebook, mean=jnp.zeros(93),
                               std=jnp.ones(93), cfg=cfg)  # fmt: skip


_features = jax.jit(api.decode_tokens)


def measured_lookahead(tok, n: int, seed: int = 0) -> int:
    """n * fpt minus the first frame of a decode of n token steps that differs from the decode
    of the same steps followed by more (random) ones."""
    fpt, (p, k, _) = tok.frames_per_token, tok.codebook.shape
    tokens = np.random.default_rng(seed).integers(0, k, (1, 3 * n, p)).astype(np.int32)
    whole = np.asarray(_features(tok, jnp.asarray(tokens)))[0, : n * fpt]
    prefix = np.asarray(_features(tok, jnp.asarray(tokens[:, :n])))[0]
    differs = np.abs(prefix - whole).max(axis=-1) > 1e-6 * max(1.0, np.abs(whole).max())
    assert differs.any(), "the prefix decode equals the longer one everywhere"
    return n * fpt - int(np.argmax(differs))


TINY = TokenizerConfig(num_codes=16, code_dim=8, width=16, depth=1, down_t=2)


@pytest.mark.parametrize(
    "cfg",
    [
        TINY,
        dataclasses.replace(TINY, down_t=1, depth=2, dilation_growth=2),
        dataclasses.replace(TINY, depth=3, dilation_growth=3),
        dataclasses.replace(
            TINY, down_t=3, depth=2, dilation_growth=2, cross_part=True, stream_impl="einsum"
        ),
        dataclasses.replace(TINY, layout="whole_body", depth=2, dilation_growth=3),
        # the shipped tokenizer's shape, random weights
        dataclasses.replace(TINY, code_dim=32, width=48, depth=2, dilation_growth=3),
    ],
    ids=["tiny", "down1", "depth3", "down3_cross_einsum", "whole_body", "shipped_shape"],
)
def test_lookahead_matches_prefix_decodes(cfg):
    tok = _random_tokenizer(cfg)
    want = decoder_lookahead_frames(cfg)
    n = -(-want // cfg.frames_per_token) + 3  # long enough that the formula is exact
    assert measured_lookahead(tok, n) == want


@pytest.fixture(scope="module")
def shipped():
    from hvla_jax.tokenizer.runner import load_tokenizer

    return load_tokenizer(SHIPPED)


def test_shipped_tokenizer_lookahead(shipped):
    want = decoder_lookahead_frames(shipped.cfg)
    assert want == 33  # 8.25 token steps: a 2-step margin handed out frames that changed
    assert measured_lookahead(shipped, 12) == want


@pytest.mark.parametrize("chunk", [1, 3, 5, 16])
def test_streamed_frames_equal_the_whole_decode(shipped, chunk):
    steps = 30
    p, k = shipped.codebook.shape[:2]
    tokens = np.random.default_rng(chunk).integers(0, k, (steps, p)).astype(np.int32)
    whole = api.decode(shipped, tokens)
    out = list(stream_joints(shipped, [tokens[i : i + chunk] for i in range(0, steps, chunk)]))
    joined = np.concatenate(out)
    assert joined.shape == whole.shape
    np.testing.assert_allclose(joined, whole, atol=1e-4)  # metres
    # the first frames wait for the look-ahead: the chunk that completes step 9
    first = -(-9 // chunk) * chunk
    assert len(out[0]) == first * shipped.frames_per_token - 33
    # the end of the stream brings exactly the frames held back
    assert len(out[-1]) == 33


def test_margin_override_and_its_check(shipped):
    tokens = np.zeros((12, shipped.codebook.shape[0]), np.int32)
    out = list(stream_joints(shipped, [tokens[:6], tokens[6:]], margin_steps=2))
    assert len(out[0]) == 4 * shipped.frames_per_token  # the override, whole steps
    with pytest.raises(ValueError, match="margin_steps"):
        list(stream_joints(shipped, [tokens], margin_steps=-1))


def test_track_stream_times_the_first_control_step_not_its_chunk(monkeypatch):
    """``first_step_s`` is when control step 1 ended, not when the first chunk's steps (6 of
    them here) did. The physics and the retargeting are stubbed: only the clock is tested."""
    import time
    import types

    from hvla_jax.control import streaming
    from hvla_jax.robot import g1
    from hvla_jax.robot import retarget as rt

    step_ends, chunk_at, step_s = [], [], 0.05

    class Stepper:
        def __init__(self, env, policy):
            pass

        def reset(self, qpos, qvel, clip, key):
            return qpos

        def step(self, ref, key, kp):
            time.sleep(step_s)
            step_ends.append(time.perf_counter())
            return np.zeros(g1.NQ), False, False, False

    def rebuild(self):  # one control frame per motion frame (50 fps), no FK
        self._ctrl_len = len(self.frames)
        self.ref = types.SimpleNamespace(qpos=np.zeros((1, self.capacity, g1.NQ)),
                                         qvel=np.zeros((1, self.capacity, g1.NQ - 1)),
                                         keypoints=np.zeros((1, self.capacity, 15, 3)))  # fmt: skip

    standing = np.zeros((1, g1.NQ))
    standing[0, 3] = 1.0
    monkeypatch.setattr(streaming, "MujocoStepper", Stepper)
    monkeypatch.setattr(streaming.StreamingTracker, "_rebuild", rebuild)
    monkeypatch.setattr(streaming.kin, "keypoints", lambda tree, q: np.zeros((len(q), 15, 3)))
    monkeypatch.setattr(rt, "stream_start", lambda p, fps, c: types.SimpleNamespace(scale=1.0))
    retargeted = lambda s, p, fps, c: (s, np.repeat(standing, len(p), 0), np.zeros(len(p)))
    monkeypatch.setattr(rt, "stream_retarget", retargeted)
    env = types.SimpleNamespace(dt=0.02, _config=types.SimpleNamespace(lookahead=(1, 2)),
                                _tree=None)  # fmt: skip
    tracker = streaming.StreamingTracker(env, None, max_frames=16, fps=50.0)

    def chunks():
        for _ in range(2):
            chunk_at.append(time.perf_counter())
            yield np.zeros((8, 15, 3), np.float32)

    t = streaming.track_stream(chunks(), tracker)["times"]
    assert sum(e < chunk_at[1] for e in step_ends) == 6  # 8 frames - lookahead 2
    assert len(step_ends) == 15
    # both measured from track_stream's start: their difference is the first step's wait
    want = step_ends[0] - chunk_at[0]
    assert t["first_step_s"] - t["first_frame_s"] == pytest.approx(want, abs=0.02)
    assert t["total_s"] >= 15 * step_s
