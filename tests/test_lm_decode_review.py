"""Review fixes of generation's argument checks: streaming chunk sizes, motion step bounds,
and the context-length check (on a tiny random language-motion model, no training)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hvla_jax import tasks
from hvla_jax.config import LMConfig
from hvla_jax.lm import generation, model, runner
from hvla_jax.text_tokenizer import TextTokenizer
from hvla_jax.vocab import for_text_tokenizer


@pytest.fixture(scope="module")
def lm():
    text = TextTokenizer.train(tasks.corpus_texts(["a person walks forward, then turns left"]))
    vocab = for_text_tokenizer(text, num_codes=8)
    cfg = LMConfig(vocab_size=vocab.size, d_model=32, n_layers=2, n_heads=4, n_kv_heads=2,
                   d_ff=48, max_len=512)  # fmt: skip
    return runner.LanguageMotionModel(model.init_params(cfg, jax.random.key(0)), cfg, vocab, text)


@pytest.mark.parametrize("chunk_steps", [0, -2])
def test_stream_motion_refuses_chunk_steps_below_one(chunk_steps):
    # 0 or less never moved advance's stop past the current step: the stream looped forever
    with pytest.raises(ValueError, match="^chunk_steps"):
        next(generation.stream_motion(None, "walk", jax.random.key(0), chunk_steps=chunk_steps))


@pytest.mark.parametrize("bounds", [dict(min_steps=8, max_steps=3), dict(min_steps=0),
                                    dict(max_steps=0), dict(max_steps=-1)])  # fmt: skip
def test_motion_step_bounds_are_checked(bounds):
    # min_steps > max_steps was silently capped at max_steps, min_steps 0 let the answer be an
    # empty <Motion></Motion>, max_steps -1 failed inside XLA
    key = jax.random.key(0)
    with pytest.raises(ValueError, match="^min_steps"):
        generation.generate_answers(None, [], key, kind="motion", **bounds)
    with pytest.raises(ValueError, match="^min_steps"):
        next(generation.stream_motion(None, "walk", key, **bounds))
    with pytest.raises(ValueError, match="^min_steps"):  # a track's triples: the same rule
        generation.generate_answers(None, [], key, kind="track", **bounds)


def test_row_min_steps_below_one_is_refused(lm):
    prompts = [generation.caption_prompt("a person walks forward")] * 2
    with pytest.raises(ValueError, match=r"1 <= min <= max <= max_steps"):
        generation.generate_answers(lm, prompts, jax.random.key(0), max_steps=4,
                                    row_min_steps=[0, 1], row_max_steps=[2, 2])  # fmt: skip


def test_a_prompt_that_fits_is_not_refused_for_its_padding(lm):
    # prompts are padded to a multiple of 32 tokens and the check used that width: a prompt
    # and answer that fit the model's positions exactly were refused
    prompt = generation.caption_prompt("a person walks forward")
    n = len(generation.prompt_ids(lm, prompt))
    steps = 4
    answer = lm.vocab.num_parts * steps + 3
    assert generation._bucket(n) + answer > n + answer
    short = dataclasses.replace(lm, cfg=dataclasses.replace(lm.cfg, max_len=n + answer))
    key = jax.random.key(1)
    got = generation.generate_answers(short, [prompt], key, max_steps=steps, temperature=0.0)
    want = generation.generate_answers(lm, [prompt], key, max_steps=steps, temperature=0.0)
    np.testing.assert_array_equal(got[0], want[0])
    streamed = list(generation.stream_motion(short, prompt, key, max_steps=steps, temperature=0.0))
    np.testing.assert_array_equal(
        np.concatenate(streamed), generation.answer_to_motion(lm, want[0])
    )
    # one position fewer does not fit
    tight = dataclasses.replace(lm, cfg=dataclasses.replace(lm.cfg, max_len=n + answer - 1))
    with pytest.raises(ValueError, match=rf"prompt \({n}\) \+ answer \({answer}\) tokens exceed"):
        generation.generate_answers(tight, [prompt], key, max_steps=steps)
    with pytest.raises(ValueError, match="exceed lm.max_len"):
        next(generation.stream_motion(tight, prompt, key, max_steps=steps))


def test_track_answers_keep_their_step_bounds_and_per_row_bounds():
    """A track answer closes only at a triple boundary between min_steps and max_steps
    triples, per row when row bounds are given (they used to be dropped: any length from one
    triple to max_steps)."""
    import jax.numpy as jnp

    from hvla_jax.lm import decode, grammar
    from hvla_jax.text_tokenizer import TextTokenizer
    from hvla_jax.vocab import for_text_tokenizer

    vocab = for_text_tokenizer(TextTokenizer.train(["a person walks"]), num_codes=8)
    close = vocab.close("Track")

    def close_allowed(fn, pos, aux=None, b=2):
        state = decode.StepState(step=jnp.int32(pos + 1), positions=jnp.zeros(b, jnp.int32),
                                 last_token=jnp.full(b, vocab.track_offset, jnp.int32),
                                 tokens=jnp.zeros((b, 40), jnp.int32), done=jnp.zeros(b, bool),
                                 aux=aux)  # fmt: skip
        out = np.asarray(fn(jnp.zeros((b, vocab.size)), state))
        return out[:, close] > grammar.NEG, (out > grammar.NEG).sum(-1)

    fn = grammar.make_logits_fn(vocab, "track", min_steps=2, max_steps=4)
    assert not close_allowed(fn, 3)[0].any()  # one triple: below min_steps
    assert not close_allowed(fn, 7)[0].any()  # inside a triple
    assert close_allowed(fn, 6)[0].all()  # two triples
    ok, n = close_allowed(fn, 12)  # four triples: only the close is left
    assert ok.all() and (n == 1).all()
    aux = {"min_steps": jnp.asarray([1, 3]), "max_steps": jnp.asarray([2, 3])}
    ok, n = close_allowed(fn, 3, aux)
    np.testing.assert_array_equal(ok, [True, False])
    ok, n = close_allowed(fn, 6, aux)
    np.testing.assert_array_equal(ok, [True, False])
    assert n[0] == 1 and n[1] > 1  # row 0 is at its max: close only


def test_sampling_runs_in_float32_whatever_the_logits_dtype():
    # bf16 logits 1000 and 1004 at temperature 3: in float32 333.3 and 334.7, token 1 with
    # probability 1 / (1 + e^-4/3) = 0.79; divided in bf16 (spacing 2 there) both become 334
    # and the draw is a coin toss
    from hvla_jax.lm import decode

    logits = jnp.asarray([[1000.0, 1004.0]] * 4000, jnp.bfloat16)
    drawn = decode.sample_logits(logits, jax.random.key(0), temperature=3.0)
    share = float(np.mean(np.asarray(drawn) == 1))
    assert abs(share - 1 / (1 + np.exp(-4 / 3))) < 0.03, share


def test_prompt_lengths_out_of_range_are_refused_with_the_row(lm):
    from hvla_jax.lm import decode

    prompt = jnp.ones((2, 6), jnp.int32)
    cache = decode.init_cache(lm.cfg, 2, 12)
    key = jax.random.key(0)
    for lengths, row in (([6, 0], 1), ([7, 3], 0)):
        with pytest.raises(
            ValueError,
            match=rf"lengths\[{row}\] = {lengths[row]}: expected a prompt length in \[1, 6\]",
        ):
            decode.prefill(lm.params, lm.cfg, prompt, jnp.asarray(lengths), cache)
        with pytest.raises(ValueError, match=rf"lengths\[{row}\]"):
            decode.generate(lm.params, lm.cfg, prompt, jnp.asarray(lengths), key, max_new_tokens=2)
        with pytest.raises(ValueError, match=rf"lengths\[{row}\]"):
            decode.start(lm.params, lm.cfg, prompt, jnp.asarray(lengths), key, max_new_tokens=2)
    with pytest.raises(ValueError, match=r"lengths: expected shape \(2,\)"):
        decode.generate(lm.params, lm.cfg, prompt, jnp.asarray([3]), key, max_new_tokens=2)
    out = decode.generate(lm.params, lm.cfg, prompt, jnp.asarray([6, 1]), key, max_new_tokens=2)
    assert out.tokens.shape == (2, 2)


def test_guided_answers_drop_the_twins_and_keep_the_tokens_of_guidance_tokens(lm, monkeypatch):
    # generate_answers with guidance_steps guides the first gt tokens, drops the twins, then
    # samples the conditional rows alone: the tokens of one decode.generate over both rows with
    # guidance_tokens=gt (which keeps the twins to the end), on the same batch and key
    from hvla_jax.lm import decode

    started, dropped = [], []
    real_start, real_drop = decode.start, decode.drop_twins

    def start(*args, **kwargs):
        started.append((args, kwargs))
        return real_start(*args, **kwargs)

    def drop(state, axis=0):
        dropped.append(int(state.step))
        return real_drop(state, axis)

    monkeypatch.setattr(decode, "start", start)
    monkeypatch.setattr(decode, "drop_twins", drop)
    key = jax.random.key(5)
    got = generation.generate_motion(lm, "a person walks", key, min_steps=4, max_steps=4,
                                     temperature=1.0, guidance=3.0, guidance_steps=2)  # fmt: skip
    gt = generation.guidance_tokens(lm, "motion", 2)
    assert dropped == [gt]
    (params, cfg, batch, lengths, rng), kwargs = started[0]
    ref = decode.generate(params, cfg, batch, lengths, rng, **kwargs, guidance_tokens=gt)
    answer = np.asarray(ref.tokens[0, : int(ref.num_tokens[0])])
    answer = answer[:-1] if answer[-1] == lm.vocab.eos_id else answer
    np.testing.assert_array_equal(got, generation.answer_to_motion(lm, answer))
