"""Review fixes: a Hugging Face folder as ``lm_train.init`` (tokenizer.json), GGUF linear rope
scaling refused unless its factor is 1, sampling arguments validated, an embedding padded
beyond its tokenizer, text fragments encoded without BOS, captions without special ids."""

from __future__ import annotations

import dataclasses
import json
import os
import re

import gguf
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hvla_jax import tasks
from hvla_jax.lm import decode, generation, grammar, runner
from hvla_jax.text_tokenizer import TextTokenizer as OwnTokenizer
from hvla_jax.vocab import Vocabulary, for_text_tokenizer
from tests.test_llama_import import (
    HF_CONFIG,
    TEXT,
    _bytes_to_unicode,
    _smollm2_path,
    _tiny_hf_weights,
    _tiny_tokenizer_meta,
    _write_hf,
)
from third_party_models import llama_import
from third_party_models import text_tokenizer as tt

SPECIALS = ["<|endoftext|>", "<|im_start|>", "<|im_end|>", "<pad>"]


def _hf_tokenizer_json(path: str, post_bos: bool = False) -> int:
    """A byte-level BPE tokenizer.json built with the tokenizers library; returns its size."""
    from tokenizers import AddedToken, Tokenizer, decoders, models, pre_tokenizers, processors

    tokens = [_bytes_to_unicode()[b] for b in range(256)] + ["Ġt", "he", "Ġthe"]
    vocab = {t: i for i, t in enumerate(tokens)}
    backend = Tokenizer(models.BPE(vocab=vocab, merges=[("Ġ", "t"), ("h", "e"), ("Ġt", "he")]))
    backend.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    backend.decoder = decoders.ByteLevel()
    backend.add_special_tokens([AddedToken(t, special=True, normalized=False) for t in SPECIALS])
    if post_bos:  # Llama-3 style: the post-processor puts BOS first
        bos = backend.token_to_id("<|im_start|>")
        backend.post_processor = processors.TemplateProcessing(
            single="<|im_start|> $A", special_tokens=[("<|im_start|>", bos)]
        )
    backend.save(path)
    return backend.get_vocab_size(with_added_tokens=True)


def _hf_folder(root, *, pad_rows: int = 0, post_bos: bool = False, tcfg: dict | None = None):
    os.makedirs(root, exist_ok=True)
    n = _hf_tokenizer_json(os.path.join(root, "tokenizer.json"), post_bos)
    hf = dict(HF_CONFIG, vocab_size=n + pad_rows, bos_token_id=260, eos_token_id=[261, 2])
    _write_hf(root, hf, _tiny_hf_weights(hf))
    if tcfg is not None:
        with open(os.path.join(root, "tokenizer_config.json"), "w") as f:
            json.dump(tcfg, f)
    return str(root), n


CHATML = "{{ '<|im_start|>system\nBe brief.<|im_end|>\n' }}"


def test_hf_folder_init_loads_with_its_tokenizer(tmp_path):
    folder, n = _hf_folder(
        tmp_path / "hf",
        tcfg={"bos_token": "<|im_start|>", "eos_token": {"content": "<|im_end|>"},
              "pad_token": "<pad>", "add_bos_token": False, "chat_template": CHATML},
    )  # fmt: skip
    params, cfg, text, side = runner._pretrained(folder)
    assert cfg.vocab_size == text.vocab_size == n
    assert params["embedding"].shape[0] == n
    sid = text.token_to_id
    assert (text.bos_id, text.eos_id, text.pad_id) == (
        sid("<|im_start|>"), sid("<|im_end|>"), sid("<pad>"),
    )  # fmt: skip
    assert text.default_system == "Be brief." and not text.add_bos
    assert text.decode(text.encode(TEXT)) == TEXT and sid("Ġthe") in text.encode("a the")
    assert set(text.special_ids) == {sid(t) for t in SPECIALS}
    assert side == ("text_tokenizer.ref", os.path.abspath(folder))
    # a work directory started from it (the side file and vocab.json train writes) loads
    work = tmp_path / "work"
    work.mkdir()
    (work / side[0]).write_text(side[1])
    vocab = for_text_tokenizer(text, num_codes=8, num_parts=5)
    (work / "vocab.json").write_text(json.dumps(dataclasses.asdict(vocab)))
    got = runner.read_vocab_and_text(str(work))
    assert got["vocab"] == vocab and got["vocab"].tag_offset == n
    assert got["text"].encode(TEXT) == text.encode(TEXT) and got["text"].eos_id == text.eos_id
    # a ref whose checkpoint went away: named
    (work / side[0]).write_text(str(tmp_path / "gone"))
    with pytest.raises(ValueError, match="text_tokenizer.ref.*no such GGUF file or Hugging"):
        runner.read_vocab_and_text(str(work))


def test_hf_tokenizer_special_ids_from_config_json_and_post_processor(tmp_path):
    folder, n = _hf_folder(tmp_path / "hf", post_bos=True)  # no tokenizer_config.json
    text = tt.load_hf_tokenizer(folder)
    assert (text.bos_id, text.eos_id, text.pad_id) == (260, 261, None)  # config.json ids
    assert text.add_bos  # what the post-processor does
    assert text.encode("hi")[0] == 260 and text.encode("hi", add_bos=False)[0] != 260
    with open(os.path.join(folder, "tokenizer_config.json"), "w") as f:
        json.dump({"eos_token": "<missing>"}, f)
    with pytest.raises(ValueError, match="tokenizer_config.json: eos_token '<missing>'"):
        tt.load_hf_tokenizer(folder)
    os.remove(os.path.join(folder, "tokenizer.json"))
    with pytest.raises(ValueError, match="needs a tokenizer.json"):
        runner._pretrained(folder)


def test_embedding_padded_beyond_the_tokenizer(tmp_path):
    folder, n = _hf_folder(tmp_path / "pad", pad_rows=5)
    want, _ = llama_import.load_hf_safetensors(folder)
    params, cfg, text, _ = runner._pretrained(folder)
    # the padding rows go: the tags then take the rows extend_vocab appends
    assert cfg.vocab_size == text.vocab_size == n
    np.testing.assert_array_equal(params["embedding"], want["embedding"][:n])
    np.testing.assert_array_equal(params["lm_head"], want["lm_head"][:, :n])
    big, big_cfg = llama_import.extend_vocab(params, cfg, 3, jax.random.key(0))
    assert big_cfg.vocab_size == Vocabulary(text_size=n).tag_offset + 3
    # a tokenizer larger than the embedding: refused with both sizes
    small, n = _hf_folder(tmp_path / "small", pad_rows=-2)
    msg = f"{small}: its tokenizer has {n} ids but the embedding only {n - 2} rows"
    with pytest.raises(ValueError, match=re.escape(msg)):
        runner._pretrained(small)


def _rope_gguf(path, **kv) -> str:
    wr = gguf.GGUFWriter(str(path), "llama")
    for key, value in kv.items():
        (wr.add_string if isinstance(value, str) else wr.add_float32)(f"llama.{key}", value)
    wr.write_header_to_file()
    wr.write_kv_data_to_file()
    wr.write_tensors_to_file()
    wr.close()
    return str(path)


def test_gguf_linear_rope_scaling_needs_factor_one(tmp_path):
    base = {"general.architecture": "llama", "llama.embedding_length": 96,
            "llama.attention.head_count": 6, "llama.block_count": 2,
            "llama.feed_forward_length": 80, "llama.attention.layer_norm_rms_epsilon": 1e-5,
            "llama.vocab_size": 67}  # fmt: skip
    for extra in ({}, {"llama.rope.scaling.type": "linear"},
                  {"llama.rope.scaling.type": "linear", "llama.rope.scaling.factor": 1.0},
                  {"llama.rope.scaling.type": "none", "llama.rope.scaling.factor": 4.0}):  # fmt: skip
        llama_import.config_from_gguf({**base, **extra}, set())
    for extra in ({"llama.rope.scaling.type": "linear", "llama.rope.scaling.factor": 4.0},
                  {"llama.rope.scaling.factor": 2.0}, {"llama.rope.scale_linear": 2.0}):  # fmt: skip
        with pytest.raises(ValueError, match="linear rope scaling is not implemented"):
            llama_import.config_from_gguf({**base, **extra}, set())
    path = _rope_gguf(tmp_path / "scaled.gguf", **{"rope.scaling.type": "linear",
                                                   "rope.scaling.factor": 4.0})  # fmt: skip
    with pytest.raises(ValueError, match=r"scaled\.gguf: GGUF llama\.rope\.scaling\.factor = 4"):
        llama_import.load_gguf(path)


def test_sampling_arguments_are_validated():
    logits = jnp.log(jnp.asarray([[0.05, 0.6, 0.3, 0.05]] * 64))
    key = jax.random.key(0)
    for kw, name in [({"temperature": -1.0}, "temperature"),
                     ({"temperature": float("nan")}, "temperature"),
                     ({"temperature": float("inf")}, "temperature"),
                     ({"temperature": 1.0, "top_p": 0.0}, "top_p"),
                     ({"temperature": 1.0, "top_p": 1.5}, "top_p"),
                     ({"temperature": 1.0, "top_k": -1}, "top_k")]:  # fmt: skip
        with pytest.raises(ValueError, match=f"^{name} "):
            decode.sample_logits(logits, key, **kw)
        with pytest.raises(ValueError, match=f"^{name} "):
            generation.generate_answers(None, [], key, **kw)  # before the model is touched
        with pytest.raises(ValueError, match=f"^{name} "):
            next(generation.stream_motion(None, "walk", key, **kw))
    # the top-ranked token always stays in the nucleus, however small top_p
    assert (decode.sample_logits(logits, key, 1.0, 0, 1e-9) == 1).all()
    # top_k beyond the vocabulary: every token
    drawn = np.asarray(decode.sample_logits(logits, key, 1.0, 99))
    np.testing.assert_array_equal(drawn, decode.sample_logits(logits, key, 1.0, 0))


def test_grammar_mask_holds_at_any_temperature():
    # the grammar masks with -1e9; divided by a temperature of 1e8 that was -10, within reach
    # of the allowed tokens' logits (then about 0): masked tokens were drawn
    vocab = for_text_tokenizer(OwnTokenizer.train(["a person waves"]), num_codes=8)
    fn = grammar.make_logits_fn(vocab, "caption")
    b = 512
    state = decode.StepState(step=jnp.int32(2), positions=jnp.zeros(b, jnp.int32),
                             last_token=jnp.full(b, 10, jnp.int32),
                             tokens=jnp.zeros((b, 4), jnp.int32), done=jnp.zeros(b, bool))  # fmt: skip
    masked = fn(jnp.zeros((b, vocab.size)), state)
    allowed = np.asarray(masked[0] > grammar.NEG)
    assert 0 < allowed.sum() < vocab.size / 2
    for temperature in (1.0, 1e8, 1e30):
        drawn = np.asarray(decode.sample_logits(masked, jax.random.key(3), temperature))
        assert allowed[drawn].all(), temperature
        for top_k, top_p in ((5, 1.0), (0, 0.5)):
            drawn = decode.sample_logits(masked, jax.random.key(4), temperature, top_k, top_p)
            assert allowed[np.asarray(drawn)].all(), (temperature, top_k, top_p)


def test_decode_entry_points_validate_sampling():
    from hvla_jax.lm import model
    from tests.test_lm_model import TINY

    params = model.init_params(TINY, jax.random.key(0))
    prompt, lengths = jnp.ones((1, 4), jnp.int32), jnp.asarray([4], jnp.int32)
    for kw in ({"temperature": -0.5}, {"temperature": 1.0, "top_p": 0.0},
               {"temperature": 1.0, "top_k": -3}):  # fmt: skip
        with pytest.raises(ValueError, match="temperature|top_p|top_k"):
            decode.generate(params, TINY, prompt, lengths, jax.random.key(1), max_new_tokens=2,
                            **kw)  # fmt: skip
    # top_k above the vocabulary is clamped, not a lax error
    out = decode.generate(params, TINY, prompt, lengths, jax.random.key(1), max_new_tokens=2,
                          temperature=1.0, top_k=TINY.vocab_size + 10)  # fmt: skip
    assert out.tokens.shape == (1, 2)


def _segments_examples():
    rng = np.random.default_rng(0)
    motion = tasks.motion_span(rng.integers(0, 8, (6, 5)))
    out = [generation.caption_prompt("a person waves with the right hand")]
    for name in ("motion_to_caption/plain", "caption_to_motion/plain"):
        tmpl = tasks.get_subtask(name).templates[0]
        out.append(tasks.fill_template(tmpl, {"<Motion>": motion,
                                              "<Caption>": tasks.caption_span("walks ahead")}))  # fmt: skip
    return out


class _OldCall:
    """A tokenizer that encodes as render_segments called it before, ``encode(text)`` (its
    own default flag), whatever it is asked."""

    def __init__(self, text):
        self.text = text

    def encode(self, s, add_bos=None):
        return self.text.encode(s)


def test_render_segments_never_inserts_bos():
    gg = tt.tokenizer_from_gguf_metadata({**_tiny_tokenizer_meta(),
                                          "tokenizer.ggml.add_bos_token": True})  # fmt: skip
    assert gg.encode("the")[0] == gg.bos_id and gg.encode("the", add_bos=False)[0] != gg.bos_id
    vocab = Vocabulary(text_size=gg.vocab_size, num_codes=8, bos_id=1, eos_id=2, pad_id=2)
    for segs in _segments_examples():
        ids = tasks.render_segments(segs, vocab, gg)
        assert gg.bos_id not in ids
    # the project's own tokenizer (the shipped model's) and SmolLM2 (add_bos false): the ids
    # are the ones the former call gave, so existing token datasets tokenize identically
    from hvla_jax import shipped

    own = runner.read_vocab_and_text(shipped.path("lm"))
    pairs = [(own["vocab"], own["text"])]
    smollm2 = _smollm2_path()
    if smollm2 is not None:
        sm = tt.load_gguf_tokenizer(smollm2)
        assert not sm.add_bos
        pairs.append((for_text_tokenizer(sm, num_codes=8), sm))
    for vocab, text in pairs:
        assert text.encode("walk", add_bos=None) == text.encode("walk", add_bos=False)
        for segs in _segments_examples():
            assert tasks.render_segments(segs, vocab, text) == tasks.render_segments(
                segs, vocab, _OldCall(text)
            )
    own_tok = OwnTokenizer.train(["a person waves"])
    assert own_tok.encode("a person", add_bos=True) == [1, *own_tok.encode("a person")]


def test_caption_grammar_excludes_special_ids():
    own = OwnTokenizer.train(["a person waves"])
    vocab = for_text_tokenizer(own, num_codes=8)
    special = grammar.text_special_ids(own)
    assert special == (0, 1, 2, 3)  # pad, bos, eos, unk
    for exclude in ((), special):
        fn = grammar.make_logits_fn(vocab, "caption", exclude_ids=exclude)
        state = decode.StepState(step=jnp.int32(2), positions=jnp.zeros(1, jnp.int32),
                                 last_token=jnp.asarray([10], jnp.int32),
                                 tokens=jnp.zeros((1, 4), jnp.int32), done=jnp.zeros(1, bool))  # fmt: skip
        allowed = np.asarray(fn(jnp.zeros((1, vocab.size)), state))[0] > grammar.NEG
        assert not allowed[[vocab.pad_id, vocab.bos_id, vocab.eos_id]].any()
        assert allowed[3] == (exclude == ())
        assert allowed[4 : vocab.text_size].all() and allowed[vocab.close("Caption")]
    gg = tt.tokenizer_from_gguf_metadata(_tiny_tokenizer_meta())
    assert set(grammar.text_special_ids(gg)) == {0, 1, 2}  # the CONTROL tokens, bos and eos
