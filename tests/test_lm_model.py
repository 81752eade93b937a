"""The Llama-architecture LM: masking, packed segments, KV-cache decoding, generation,
sharding, FLOP counts. Tiny random models; one GPU-only test of cuDNN against XLA attention."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hvla_jax.config import LMConfig
from hvla_jax.flops import count_flops
from hvla_jax.lm import decode, flops, model, sharding
from tests.conftest import xla_flags_with_devices

TINY = LMConfig(vocab_size=61, d_model=32, n_layers=2, n_heads=4, n_kv_heads=2, d_ff=48, max_len=64)


@pytest.fixture(scope="module")
def params():
    p = model.init_params(TINY, jax.random.key(0))
    # larger than the 0.02 init so that attention is far from uniform and the logits differ
    # clearly between positions (a mask or position bug then changes them visibly)
    return jax.tree.map(lambda x: x * 8.0 if x.ndim > 2 else x, p)


def _tokens(key, shape):
    return jax.random.randint(jax.random.key(key), shape, 0, TINY.vocab_size, jnp.int32)


def test_param_tree_has_logical_axes_and_counted_size():
    for cfg in (TINY, dataclasses.replace(TINY, tie_embeddings=False)):
        # shapes and names only: nothing is computed
        boxed = jax.eval_shape(lambda c=cfg: model.init_params(c, jax.random.key(0), boxed=True))
        leaves = jax.tree.leaves(boxed, is_leaf=lambda x: isinstance(x, nn.LogicallyPartitioned))
        assert all(isinstance(x, nn.LogicallyPartitioned) for x in leaves)
        for x in leaves:
            assert len(x.names) == x.value.ndim
        stacked = boxed["layers"]["attn"]["q"]
        assert stacked.names == ("layers", "embed", "heads", "head_dim")
        assert stacked.value.shape == (cfg.n_layers, cfg.d_model, cfg.n_heads, cfg.dim_per_head)
        assert ("lm_head" in boxed) == (not cfg.tie_embeddings)
        assert sum(x.value.size for x in leaves) == flops.num_params(cfg)
    assert flops.num_params(LMConfig()) == 134_515_008  # SmolLM2-135M


def test_causal(params):
    tok = _tokens(1, (2, 12))
    base = model.forward(params, TINY, tok)
    changed = model.forward(params, TINY, tok.at[:, 7].set((tok[:, 7] + 1) % TINY.vocab_size))
    np.testing.assert_allclose(base[:, :7], changed[:, :7], atol=1e-6)
    assert np.abs(base[:, 7:] - changed[:, 7:]).max() > 1e-3


def test_packed_segments_equal_separate_sequences(params):
    a, b = _tokens(2, (1, 5)), _tokens(3, (1, 4))
    packed = jnp.concatenate([a, b, jnp.zeros((1, 3), jnp.int32)], axis=1)
    seg = jnp.asarray([[1] * 5 + [2] * 4 + [0] * 3])
    np.testing.assert_array_equal(
        model.segment_positions(seg), [[0, 1, 2, 3, 4, 0, 1, 2, 3, 0, 1, 2]]
    )
    out = model.forward(params, TINY, packed, segment_ids=seg)
    np.testing.assert_allclose(out[:, :5], model.forward(params, TINY, a), atol=2e-5)
    np.testing.assert_allclose(out[:, 5:9], model.forward(params, TINY, b), atol=2e-5)
    # without the segment mask the second sequence would see the first
    unmasked = model.forward(params, TINY, packed, positions=model.segment_positions(seg))
    assert np.abs(unmasked[:, 5:9] - out[:, 5:9]).max() > 1e-3


def test_cached_decoding_matches_full_forward_on_ragged_batch(params):
    full_len, prompt_t = 12, 7
    seq = _tokens(4, (2, full_len))
    lengths = jnp.asarray([7, 3], jnp.int32)
    ref = model.forward(params, TINY, seq)  # [2, 12, V]
    # right-padded prompts: row 1's pad slots hold junk tokens that decoding overwrites
    prompt = jnp.where(jnp.arange(prompt_t) < lengths[:, None], seq[:, :prompt_t], 5)
    cache = decode.init_cache(TINY, 2, max_len=16)
    last, cache = jax.jit(decode.prefill, static_argnums=1)(params, TINY, prompt, lengths, cache)
    np.testing.assert_allclose(last[0], ref[0, 6], atol=2e-5)
    np.testing.assert_allclose(last[1], ref[1, 2], atol=2e-5)
    step = jax.jit(decode.decode_step, static_argnums=1)
    for i in range(4):
        pos = lengths + i
        logits, cache = step(params, TINY, seq[jnp.arange(2), pos], cache)
        np.testing.assert_array_equal(cache["end_index"][0], pos + 1)
        for r in range(2):
            np.testing.assert_allclose(logits[r], ref[r, pos[r]], atol=2e-5)


def _naive_greedy(params, prompt, n):
    # one fixed-size buffer (one compilation); causality makes the zeros after the end inert
    buf = np.zeros((1, len(prompt) + n), np.int32)
    buf[0, : len(prompt)] = prompt
    for i in range(len(prompt), len(prompt) + n):
        buf[0, i] = int(jnp.argmax(model.forward(params, TINY, jnp.asarray(buf))[0, i - 1]))
    return buf[0, len(prompt) :].tolist()


def test_generate_greedy_matches_full_forward_argmax(params):
    prompt = _tokens(5, (2, 6))
    lengths = jnp.asarray([6, 4], jnp.int32)
    out = decode.generate(params, TINY, prompt, lengths, jax.random.key(0), max_new_tokens=5)
    for r in range(2):
        want = _naive_greedy(params, [int(t) for t in prompt[r, : int(lengths[r])]], 5)
        assert out.tokens[r].tolist() == want
    assert out.num_tokens.tolist() == [5, 5] and not out.done.any()


def _position_code(logits, state: decode.StepState):
    # allow exactly one token per row, a function of the position it will take
    allowed = 10 + state.positions % 5
    return jnp.where(jnp.arange(logits.shape[-1]) == allowed[:, None], 0.0, -jnp.inf)


def _stop_at_step_two(logits, state: decode.StepState):
    forced = jnp.where(state.step == 2, 7, 3 + state.step)
    return jnp.where(jnp.arange(logits.shape[-1]) == forced, 0.0, -1e9) + 0 * logits


def test_generate_hook_sees_positions_and_eos_stops(params):
    prompt = _tokens(6, (2, 5))
    lengths = jnp.asarray([5, 2], jnp.int32)
    out = decode.generate(
        params, TINY, prompt, lengths, jax.random.key(0), max_new_tokens=4,
        logits_fn=_position_code,
    )  # fmt: skip
    for r, n in enumerate([5, 2]):
        assert out.tokens[r].tolist() == [10 + (n + i) % 5 for i in range(4)]
    out = decode.generate(
        params, TINY, prompt, lengths, jax.random.key(0), max_new_tokens=6, eos_ids=(7,),
        logits_fn=_stop_at_step_two, pad_id=60,
    )  # fmt: skip
    assert out.tokens.tolist() == [[3, 4, 7, 60, 60, 60]] * 2
    assert out.num_tokens.tolist() == [3, 3] and out.done.all()


def test_sampling_top_k_and_temperature(params):
    logits = jnp.asarray([[0.0, 3.0, 1.0, 2.5, -1.0]] * 256)
    keys = jax.random.key(1)
    greedy = decode.sample_logits(logits, keys)
    assert (greedy == 1).all()
    assert (decode.sample_logits(logits, keys, temperature=1.0, top_k=1) == 1).all()
    drawn = np.asarray(decode.sample_logits(logits, keys, temperature=1.0, top_k=2))
    assert set(drawn.tolist()) == {1, 3}  # both top-2 tokens appear, nothing else
    hot = np.asarray(decode.sample_logits(logits, keys, temperature=100.0))
    assert len(set(hot.tolist())) == 5  # a high temperature flattens the distribution
    prompt = _tokens(7, (2, 4))
    lengths = jnp.asarray([4, 4], jnp.int32)
    a = decode.generate(params, TINY, prompt, lengths, jax.random.key(3), max_new_tokens=6,
                        temperature=1.0, top_k=8)  # fmt: skip
    b = decode.generate(params, TINY, prompt, lengths, jax.random.key(3), max_new_tokens=6,
                        temperature=1.0, top_k=8)  # fmt: skip
    np.testing.assert_array_equal(a.tokens, b.tokens)  # deterministic given the key


def test_analytic_flops_match_the_traced_program(params):
    for cfg in (TINY, dataclasses.replace(TINY, tie_embeddings=False, head_dim=16)):
        p = jax.eval_shape(lambda c=cfg: model.init_params(c, jax.random.key(0)))
        b, t = 2, 10
        x = jax.ShapeDtypeStruct((b, t), jnp.int32)
        traced = count_flops(lambda p, x, c=cfg: model.forward(p, c, x), p, x)
        assert traced / (b * t) == pytest.approx(flops.forward_flops_per_token(cfg, t), rel=1e-9)
    big = LMConfig()
    assert flops.train_flops_per_token(big, 2048) > 6 * flops.matmul_params(big)
    assert flops.forward_flops_per_token(big, 2048, causal=True) < flops.forward_flops_per_token(
        big, 2048
    )


def test_bfloat16_compute_tracks_float32(params):
    tok = _tokens(9, (2, 10))
    ref = model.forward(params, TINY, tok)
    low = model.forward(params, dataclasses.replace(TINY, dtype="bfloat16"), tok)
    assert low.dtype == jnp.float32
    assert np.abs(low - ref).max() < 0.1 * np.abs(ref).max()
    assert (np.argmax(low, -1) == np.argmax(ref, -1)).mean() > 0.9


_SHARDED_SCRIPT = textwrap.dedent(
    """
    import dataclasses, json
    import flax.linen as nn, jax, jax.numpy as jnp, numpy as np
    from hvla_jax.config import LMConfig
    from hvla_jax.lm import model, sharding
    cfg = LMConfig(**json.loads({cfg!r}))
    tok = jax.random.randint(jax.random.key(1), (4, 10), 0, cfg.vocab_size, jnp.int32)
    mesh = sharding.make_mesh(4, fsdp=2)
    sharded = sharding.init_sharded(cfg, jax.random.key(0), mesh)
    # the same values on one device, no mesh, no rules
    params = jax.device_put(jax.device_get(sharded), jax.devices()[0])
    ref = np.asarray(model.forward(params, cfg, tok))
    tok_s = jax.device_put(tok, sharding.batch_sharding(mesh))
    with jax.set_mesh(mesh), nn.logical_axis_rules(sharding.RULES):
        out = jax.jit(model.forward, static_argnums=1)(sharded, cfg, tok_s)
    q = sharded["layers"]["attn"]["q"]
    print(json.dumps(dict(
        devices=len(jax.devices()), diff=float(np.abs(np.asarray(out) - ref).max()),
        q_shard=list(q.addressable_shards[0].data.shape), q_shape=list(q.shape),
        out_spec=str(out.sharding.spec),
        single=str(params["layers"]["attn"]["q"].sharding),
    )))
    """
)


def test_sharded_2x2_mesh_matches_one_device():
    cfg = dataclasses.replace(TINY, tie_embeddings=False)
    env = dict(os.environ, XLA_FLAGS=xla_flags_with_devices(4), JAX_PLATFORMS="cpu")
    script = _SHARDED_SCRIPT.format(cfg=json.dumps(dataclasses.asdict(cfg)))
    res = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True,
                         timeout=300)  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    got = json.loads(res.stdout.strip().splitlines()[-1])
    assert got["devices"] == 4
    assert "SingleDeviceSharding" in got["single"]
    # q [L, D, N, H] is split along D (embed) over the 2-way fsdp axis
    assert got["q_shard"] == [cfg.n_layers, cfg.d_model // 2, cfg.n_heads, cfg.dim_per_head]
    assert "data" in got["out_spec"] and "fsdp" in got["out_spec"]
    assert got["diff"] < 1e-5


def test_param_shardings_cover_the_tree():
    mesh = sharding.make_mesh(1, fsdp=1)
    shard_tree = sharding.param_shardings(TINY, mesh)
    p = model.init_params(TINY, jax.random.key(0))
    assert jax.tree.structure(shard_tree) == jax.tree.structure(p)
    placed = jax.device_put(p, shard_tree)
    np.testing.assert_array_equal(placed["embedding"], p["embedding"])
    with pytest.raises(ValueError, match="fsdp"):
        sharding.make_mesh(1, fsdp=2)


@pytest.mark.gpu
@pytest.mark.skipif(jax.default_backend() != "gpu", reason="needs a GPU (cuDNN attention)")
def test_cudnn_attention_matches_xla_on_gpu():
    cfg = LMConfig(vocab_size=256, d_model=256, n_layers=2, n_heads=4, n_kv_heads=2, d_ff=512,
                   dtype="bfloat16", max_len=256)  # fmt: skip
    p = model.init_params(cfg, jax.random.key(0))
    p = jax.tree.map(lambda x: x * 4.0 if x.ndim > 2 else x, p)
    tok = jax.random.randint(jax.random.key(1), (2, 128), 0, cfg.vocab_size, jnp.int32)
    seg = jnp.where(jnp.arange(128) < 80, 1, 2)[None].repeat(2, 0)
    for segment_ids in (None, seg):
        xla = jax.jit(model.forward, static_argnums=1)(p, cfg, tok, None, segment_ids)
        cfg_c = dataclasses.replace(cfg, attention_impl="cudnn")
        cud = jax.jit(model.forward, static_argnums=1)(p, cfg_c, tok, None, segment_ids)
        scale = float(jnp.abs(xla).max())
        assert float(jnp.abs(cud - xla).max()) < 0.05 * scale
        assert float((jnp.argmax(cud, -1) == jnp.argmax(xla, -1)).mean()) > 0.95


def test_chunked_decoding_gives_the_one_shot_tokens():
    """decode.start + advance in chunks of any size = one generate call (same key)."""
    params = model.init_params(TINY, jax.random.key(0))
    prompt = jnp.array([[1, 2, 3, 4], [5, 6, 0, 0]], jnp.int32)
    lengths = jnp.array([4, 2])
    opts = dict(max_new_tokens=9, temperature=1.0)
    whole = decode.generate(params, TINY, prompt, lengths, jax.random.key(7), **opts)
    state = decode.start(params, TINY, prompt, lengths, jax.random.key(7), **opts)
    for until in (2, 3, 7, 9):
        state = decode.advance(params, TINY, state, jnp.int32(until), **opts)
        assert int(state.step) == until
    out = decode.finish(state)
    np.testing.assert_array_equal(np.asarray(out.tokens), np.asarray(whole.tokens))


def test_guidance_weights_zero_and_one_sample_from_one_half(params):
    """Classifier-free guidance over [A; B] rows: w = 1 samples from A's distribution and w = 0
    from B's (each half fed the same tokens), so with one key they give exactly the unguided
    tokens of A alone and of B alone; a twin equal to its prompt leaves any w without effect."""
    a = jnp.asarray([[1, 2, 3, 4, 5, 6], [7, 8, 9, 10, 0, 0]], jnp.int32)
    b = jnp.asarray([[11, 12, 13, 0, 0, 0], [14, 15, 16, 17, 18, 19]], jnp.int32)
    la, lb = jnp.asarray([6, 4], jnp.int32), jnp.asarray([3, 6], jnp.int32)
    both, lengths = jnp.concatenate([a, b]), jnp.concatenate([la, lb])
    opts = dict(max_new_tokens=8, temperature=1.0, top_k=8)
    key = jax.random.key(5)
    alone_a = decode.generate(params, TINY, a, la, key, **opts).tokens
    alone_b = decode.generate(params, TINY, b, lb, key, **opts).tokens
    assert not np.array_equal(alone_a, alone_b)
    # guidance 1.0 is "off", so 1 + 1e-9 takes the guided program with the same mathematics
    w1 = decode.generate(params, TINY, both, lengths, key, guidance=1.0 + 1e-9, **opts)
    w0 = decode.generate(params, TINY, both, lengths, key, guidance=0.0, **opts)
    assert w1.tokens.shape == (2, 8)
    np.testing.assert_array_equal(w1.tokens, alone_a)
    np.testing.assert_array_equal(w0.tokens, alone_b)
    same = decode.generate(params, TINY, jnp.concatenate([a, a]), jnp.concatenate([la, la]), key,
                           guidance=3.0, **opts)  # fmt: skip
    np.testing.assert_array_equal(same.tokens, alone_a)
    with pytest.raises(ValueError, match="2B rows"):
        decode.generate(params, TINY, both[:3], lengths[:3], key, guidance=2.0, **opts)


def test_guidance_on_the_first_tokens_only(params):
    """guidance_tokens k: the first k tokens are guided, the rest sampled at w = 1. With w = 0
    (B's distribution) and greedy decoding, the first k tokens are B's own and the rest are
    what A alone continues from its prompt followed by those k tokens."""
    a = jnp.asarray([[1, 2, 3, 4, 5, 6], [7, 8, 9, 10, 0, 0]], jnp.int32)
    b = jnp.asarray([[11, 12, 13, 0, 0, 0], [14, 15, 16, 17, 18, 19]], jnp.int32)
    la, lb = jnp.asarray([6, 4], jnp.int32), jnp.asarray([3, 6], jnp.int32)
    both, lengths = jnp.concatenate([a, b]), jnp.concatenate([la, lb])
    key, k, n = jax.random.key(0), 3, 8
    whole = decode.generate(params, TINY, both, lengths, key, max_new_tokens=n, guidance=0.0)
    first = decode.generate(params, TINY, both, lengths, key, max_new_tokens=n, guidance=0.0,
                            guidance_tokens=k).tokens  # fmt: skip
    np.testing.assert_array_equal(first[:, :k], whole.tokens[:, :k])
    ext = np.zeros((2, 6 + k), np.int32)
    for r in range(2):
        ext[r, : la[r]] = a[r, : la[r]]
        ext[r, la[r] : la[r] + k] = first[r, :k]
    rest = decode.generate(params, TINY, jnp.asarray(ext), la + k, key, max_new_tokens=n - k)
    np.testing.assert_array_equal(first[:, k:], rest.tokens)
    assert not np.array_equal(first, whole.tokens)  # the unguided tail is A's, not B's
    every = decode.generate(params, TINY, both, lengths, key, max_new_tokens=n, guidance=0.0,
                            guidance_tokens=n).tokens  # fmt: skip
    np.testing.assert_array_equal(every, whole.tokens)
    with pytest.raises(ValueError, match="guidance_tokens"):
        decode.generate(params, TINY, both, lengths, key, max_new_tokens=n, guidance=2.0,
                        guidance_tokens=-1)  # fmt: skip


def test_dropping_the_twins_after_the_guided_tokens_changes_no_token(params):
    a = jnp.asarray([[1, 2, 3, 4, 5, 6], [7, 8, 9, 10, 0, 0]], jnp.int32)
    b = jnp.asarray([[11, 12, 13, 0, 0, 0], [14, 15, 16, 17, 18, 19]], jnp.int32)
    both = jnp.concatenate([a, b])
    lengths = jnp.asarray([6, 4, 3, 6], jnp.int32)
    opts = dict(max_new_tokens=8, temperature=1.0, top_k=8)
    key = jax.random.key(7)
    ref = decode.generate(params, TINY, both, lengths, key, guidance=3.0, guidance_tokens=3, **opts)
    st = decode.start(params, TINY, both, lengths, key, guidance=3.0, **opts)
    st = decode.advance(params, TINY, st, jnp.int32(3), guidance=3.0, **opts)
    st = decode.drop_twins(st)
    assert st.tokens.shape == (2, 8) and st.cache["k"].shape[1] == 2
    st = decode.advance(params, TINY, st, jnp.int32(8), **opts)
    np.testing.assert_array_equal(decode.finish(st).tokens, ref.tokens)
    with pytest.raises(ValueError, match="2B rows"):
        decode.drop_twins(st.replace(last=st.last[:1]))


def test_guided_logits_extrapolate_from_the_unconditional_rows():
    cond = jnp.log(jnp.asarray([[0.7, 0.2, 0.1]]))
    uncond = jnp.log(jnp.asarray([[0.4, 0.4, 0.2]]))
    g = decode.guided_logits(jnp.concatenate([cond, uncond]), 2.0)
    np.testing.assert_allclose(g, uncond + 2.0 * (cond - uncond), rtol=1e-5)
    assert int(jnp.argmax(g)) == 0 and float(g[0, 1]) < float(uncond[0, 1])
