"""Prompt-swap gains: how much a language model's answers depend on each condition."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hvla_jax import shipped, tasks
from hvla_jax.cli import main
from hvla_jax.lm import probe, runner


@pytest.fixture(scope="module")
def shipped_lm_and_clips(tmp_path_factory):
    """The shipped LM, and 48 synthetic clips tokenised by the shipped tokenizer."""
    from data_pipelines.instructions import TokenDataset

    root = tmp_path_factory.mktemp("probe")
    ds, tokens = str(root / "ds"), str(root / "tokens")
    assert main(["data", "synth", "--num-clips", "48", "--seed", "5", "--out", ds,
                 "--workers", "1"]) == 0  # fmt: skip
    assert main(["lm", "data", "--data", ds, "--tokenizer", shipped.path("tokenizer"),
                 "--out", tokens, "--no-progress"]) == 0  # fmt: skip
    data = TokenDataset(tokens)
    lm = runner.load_lm(shipped.path("lm"))
    return lm, [data.clip(i) for i in range(len(data))], tokens


def test_derangement_moves_every_row():
    rng = np.random.default_rng(0)
    for n in (2, 3, 17):
        p = probe.derangement(n, rng)
        assert sorted(p) == list(range(n)) and not (p == np.arange(n)).any()
    with pytest.raises(ValueError, match="at least 2"):
        probe.derangement(1, rng)


def test_answer_loss_is_the_training_loss(shipped_lm_and_clips):
    lm, clips, _ = shipped_lm_and_clips
    sub = tasks.get_subtask("caption_to_motion/plain")
    clip = next(c for c in clips if c.captions and c.steps <= 40)
    prompt, answer = tasks.tokenize_example(sub.make(clip, np.random.default_rng(0)), lm.vocab,
                                            lm.text)  # fmt: skip
    seq = np.concatenate([prompt, answer])
    n, L = len(seq) - 1, 384
    batch = {k: np.zeros((1, L), np.int32) for k in ("tokens", "targets", "loss_mask",
                                                       "segment_ids", "positions")}  # fmt: skip
    batch["tokens"][0, :n], batch["targets"][0, :n] = seq[:-1], seq[1:]
    batch["loss_mask"][0, len(prompt) - 1 : n] = 1
    batch["segment_ids"][0, :n], batch["positions"][0, :n] = 1, np.arange(n)
    want = runner.evaluate(lm.params, lm.cfg, [{k: jnp.asarray(v) for k, v in batch.items()}])
    got = probe.answer_nll(lm.params, lm.cfg, [(prompt, answer)], seq_len=L, batch_size=4)
    assert got.shape == (1,) and got[0] == pytest.approx(want["loss"], rel=1e-5)


def test_a_model_that_cannot_attend_gains_nothing(shipped_lm_and_clips):
    lm, clips, _ = shipped_lm_and_clips
    p = jax.tree.map(lambda a: a, lm.params)
    p["layers"]["attn"]["o"] = jnp.zeros_like(p["layers"]["attn"]["o"])  # each token sees itself
    blind = dataclasses.replace(lm, params=p)
    gains = probe.prompt_gains(blind, clips[:24], ("caption_to_motion/plain",
                                                    "occlusion_to_motion/arms"))  # fmt: skip
    assert set(gains) == {"caption_to_motion/plain", "occlusion_to_motion/arms"}
    for g in gains.values():
        assert abs(g["gain"]) < 1e-5 and g["examples"] >= 2
        assert len(g["gain_by_part"]) == lm.vocab.num_parts
        assert all(v is not None and abs(v) < 1e-5 for v in g["gain_by_part"])
        assert len(g["gain_by_step"]) == len(g["step_bins"])
        assert all(v is None or abs(v) < 1e-5 for v in g["gain_by_step"])


def test_the_shipped_model_reads_occluded_motion(shipped_lm_and_clips):
    # the visible parts of an occluded motion are in the prompt: swapping it costs the model
    # (RESULTS.md: +0.22 nats/token for the shipped model on 128 held-out clips, +0.06 for
    # the 700-step model it replaced); the interval must clear zero
    lm, clips, _ = shipped_lm_and_clips
    g = probe.prompt_gains(lm, clips, ("occlusion_to_motion/arms",))["occlusion_to_motion/arms"]
    assert g["gain_lo"] > 0.01, g
    assert g["loss_swapped"] > g["loss"] and g["gain_lo"] < g["gain"] < g["gain_hi"]
    assert g["gain_per_answer"] > 0 and g["answer_tokens"] > 5 * 2  # 5 parts, >= 2 steps
    # the parts it can copy (legs, torso: visible in the prompt) gain more than the hidden arms
    legs_torso, arms = g["gain_by_part"][:3], g["gain_by_part"][3:]
    assert min(legs_torso) > max(arms), g["gain_by_part"]


def test_lm_eval_reports_gains_and_rejects_unknown_subtasks(shipped_lm_and_clips, tmp_path,
                                                            capsys):  # fmt: skip
    _, _, tokens = shipped_lm_and_clips
    out = str(tmp_path / "eval.json")
    args = ["lm", "eval", "--workdir", shipped.path("lm"), "--tokens", tokens, "--split", "train",
            "--batches", "1", "--seq-len", "384"]  # fmt: skip
    assert main([*args, "--gains", "time_to_motion/frames", "--gain-clips", "8",
                 "--out", out]) == 0  # fmt: skip
    with open(out) as f:
        rep = json.load(f)
    g = rep["prompt_gain"]["time_to_motion/frames"]
    assert g["examples"] == 8 and np.isfinite(g["gain"]) and np.isfinite(rep["loss"])
    assert rep["caption_crop"] == "random"
    # the split named is the one the model trained on: said (the model's key by default)
    assert rep["split_key"] == "split_random"
    assert "split_random=train, the split this model trained on" in capsys.readouterr().err
    # held-out batches cropped as a start-crop run trains: the same examples, other windows
    start = str(tmp_path / "start.json")
    assert main([*args, "--gains", "none", "--caption-crop", "start", "--out", start]) == 0
    with open(start) as f:
        rep_start = json.load(f)
    assert rep_start["caption_crop"] == "start" and np.isfinite(rep_start["loss"])
    assert rep_start["loss"] != rep["loss"]
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main([*args, "--caption-crop", "middle"])
    assert e.value.code == 2
    assert "--caption-crop" in capsys.readouterr().err
    assert main([*args, "--gains", "caption_to_motion/fancy"]) == 2
    err = capsys.readouterr().err
    assert "--gains" in err and "caption_to_motion/fancy" in err
    assert main([*args, "--gain-clips", "1"]) == 2
    assert "--gain-clips 1" in capsys.readouterr().err


def test_gains_split_by_part_and_by_token_step():
    from hvla_jax.vocab import Vocabulary

    v = Vocabulary(text_size=100, num_parts=2, num_codes=4)
    codes = [v.code_id(p, 1) for _ in range(4) for p in range(2)]  # 4 token steps of 2 parts
    answer = np.array([v.open("Motion"), *codes, v.close("Motion"), v.eos_id])
    true, swapped = np.zeros(len(answer)), np.arange(len(answer), dtype=float)  # gain = index
    r = probe._by_part(v, [answer], [true], [swapped])
    assert r["gain_by_part"] == [4.0, 5.0]  # codes at 1, 3, 5, 7 and 2, 4, 6, 8
    assert r["loss_by_part"] == [0.0, 0.0]
    assert r["step_bins"] == [0, 1, 2, 4, 8, 16]
    assert r["gain_by_step"] == [1.5, 3.5, 6.5, None, None, None]  # steps 0, 1, 2-3


def test_a_model_trained_with_cudnn_attention_loads_on_a_cpu(shipped_lm_and_clips, tmp_path):
    """A GPU run's model (lm.attention_impl="cudnn") is scored and sampled on CPUs too."""
    import shutil

    if jax.default_backend() == "gpu":
        pytest.skip("the fallback is for machines without a GPU")
    lm, clips, _ = shipped_lm_and_clips
    gpu_dir = tmp_path / "lm_cudnn"
    shutil.copytree(shipped.path("lm"), gpu_dir)
    with open(gpu_dir / "config.json") as f:
        saved = json.load(f)
    saved["lm"]["attention_impl"] = "cudnn"
    with open(gpu_dir / "config.json", "w") as f:
        json.dump(saved, f)
    loaded = runner.load_lm(str(gpu_dir))
    assert loaded.cfg.attention_impl == "xla"
    assert dataclasses.replace(loaded.cfg, attention_impl=lm.cfg.attention_impl) == lm.cfg
    sub = tasks.get_subtask("caption_to_motion/plain")
    clip = next(c for c in clips if c.captions and c.steps <= 40)
    pair = tasks.tokenize_example(sub.make(clip, np.random.default_rng(0)), lm.vocab, lm.text)
    want = probe.answer_nll(lm.params, lm.cfg, [pair], seq_len=384, batch_size=4)
    got = probe.answer_nll(loaded.params, loaded.cfg, [pair], seq_len=384, batch_size=4)
    np.testing.assert_array_equal(got, want)
