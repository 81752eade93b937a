"""The language-motion model from the command line, end to end on a tiny real pipeline:
synthetic clips -> tokenizer -> token dataset -> two-stage training -> generation."""

import json
import os

import numpy as np
import pytest

from hvla_jax.cli import main


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    root = tmp_path_factory.mktemp("lmcli")
    ds, tok, tokens, lm = (str(root / n) for n in ("ds", "tok", "tokens", "lm"))
    assert (
        main(["data", "synth", "--num-clips", "30", "--seed", "3", "--out", ds, "--workers", "1"])
        == 0
    )
    assert main(["tokenizer", "train", "--config", "experiments/tokenizer_ci_tiny.py", "--data", ds,
                 "--workdir", tok, "--no-progress", "--steps", "30"]) == 0  # fmt: skip
    assert (
        main(["lm", "data", "--data", ds, "--tokenizer", tok, "--out", tokens, "--no-progress"])
        == 0
    )
    assert main(["lm", "train", "--config", "experiments/lm_ci_tiny.py", "--tokens", tokens,
                 "--workdir", lm, "--no-progress", "--set", "lm_train.low_quality_steps=10",
                 "--set", "lm_train.high_quality_steps=5"]) == 0  # fmt: skip
    return root, ds, tok, tokens, lm


def test_token_dataset_covers_every_clip(pipeline):
    from data_pipelines.dataset import MotionDataset
    from data_pipelines.instructions import TokenDataset

    _, ds, _, tokens, _ = pipeline
    data, motion = TokenDataset(tokens), MotionDataset(ds)
    assert len(data) == len(motion)
    for i in range(len(data)):
        r = data.index[i]
        assert r["steps"] == -(-motion.index[i]["num_frames"] // 4)
        assert r["captions"] == motion.index[i]["captions"]


def test_token_dataset_joins_several_folders_in_order(pipeline, tmp_path, capsys):
    from data_pipelines.dataset import MotionDataset, write_dataset
    from data_pipelines.instructions import TokenDataset
    from hvla_jax.clip import make_clip

    _, ds, tok, tokens, _ = pipeline
    motion = MotionDataset(ds)
    # a second folder, as a vision dataset's motions/: captioned, its own split key only
    extra = str(tmp_path / "extra")
    clips = [make_clip(motion.joints(i)[: 24 + 8 * i], 20.0, captions=(f"kick the ball {i}",),
                       source_id=f"extra/{i}", quality="synthetic",
                       meta={"split_vision": "train", "image_index": i})
             for i in range(3)]  # fmt: skip
    write_dataset(clips, extra, source="extra", fps=20.0, progress=False,
                  stats_split=("split_vision", "train"))  # fmt: skip
    joined = str(tmp_path / "joined")
    assert main(["lm", "data", "--data", ds, "--data", extra, "--tokenizer", tok,
                 "--out", joined, "--no-progress"]) == 0  # fmt: skip
    one, both = TokenDataset(tokens), TokenDataset(joined)
    assert len(both) == len(one) + 3
    n = one.tokens.shape[0]
    # the first folder's clips come first, coded as when it was built alone
    np.testing.assert_array_equal(both.tokens[:n], one.tokens)
    assert both.index[: len(one)] == one.index
    for k, r in enumerate(both.index[len(one) :]):
        assert r["captions"] == [f"kick the ball {k}"] and r["meta"]["image_index"] == k
        assert r["steps"] == (24 + 8 * k) // 4
    # a clip without a split_random split trains
    assert set(range(len(one), len(both))) <= set(both.indices("train"))
    assert both.info["data_dirs"] == [os.path.abspath(ds), os.path.abspath(extra)]

    capsys.readouterr()
    assert main(["lm", "data", "--data", ds, "--data", ds + "/", "--tokenizer", tok,
                 "--out", str(tmp_path / "twice"), "--no-progress"]) != 0  # fmt: skip
    assert "data_dir (--data): a folder is named twice" in capsys.readouterr().err
    slow = str(tmp_path / "slow")
    write_dataset([make_clip(motion.joints(0), 30.0, quality="synthetic")], slow, source="s",
                  fps=30.0, progress=False)  # fmt: skip
    assert main(["lm", "data", "--data", ds, "--data", slow, "--tokenizer", tok,
                 "--out", str(tmp_path / "slowtok"), "--no-progress"]) != 0  # fmt: skip
    err = capsys.readouterr().err
    assert "fps 30.0 != tokenizer fps 20.0" in err and slow in err


def test_generate_writes_a_clip_of_the_asked_duration(pipeline):
    root, ds, tok, _, lm = pipeline
    out = str(root / "gen")
    assert main(["generate", "a person walks forward", "--workdir", lm, "--tokenizer", tok,
                 "--out", out, "--time", "2s", "--num", "2"]) == 0  # fmt: skip
    for i in range(2):
        z = np.load(os.path.join(out, f"motion_{i:02d}.npz"))
        assert z["joints"].shape == (40, 15, 3) and np.isfinite(z["joints"]).all()
        assert z["tokens"].shape == (10, 5)
        assert os.path.getsize(os.path.join(out, f"motion_{i:02d}.gif")) > 0
    assert main(["generate", "wave", "--workdir", lm, "--tokenizer", tok, "--out", out,
                 "--occlude", f"left_arm:{ds}:0"]) == 0  # fmt: skip


def test_describe_answers_caption_and_time(pipeline, capsys):
    _, ds, tok, _, lm = pipeline
    assert main(["lm", "describe", f"{ds}:1", "--workdir", lm, "--tokenizer", tok]) == 0
    out = json.loads(capsys.readouterr().out)
    assert isinstance(out["caption"], str) and out["frames"] >= 0 and out["seconds"] >= 0


def test_bad_input_is_one_clear_line(pipeline, capsys, tmp_path):
    _, ds, tok, _, lm = pipeline
    args = ["--workdir", lm, "--tokenizer", tok, "--out", str(tmp_path / "g")]
    assert main(["generate", "a <Dance> move", *args]) == 2
    assert "unknown tag <Dance>" in capsys.readouterr().err
    assert main(["generate", "x", *args, "--state-from", str(tmp_path / "missing.npz")]) == 2
    assert "missing.npz" in capsys.readouterr().err
    assert main(["generate", "x", *args, "--time", "soon"]) == 2
    assert "--time 'soon'" in capsys.readouterr().err
    # a tokenizer whose codebook differs from the model's vocabulary
    other = str(tmp_path / "tok64")
    assert main(["tokenizer", "train", "--config", "experiments/tokenizer_ci_tiny.py", "--data", ds,
                 "--workdir", other, "--no-progress", "--steps", "2", "--no-eval",
                 "--set", "tokenizer.num_codes=64"]) == 0  # fmt: skip
    # --no-eval: no held-out evaluation at the last step (the pipeline's tokenizer has one)
    assert "held-out reconstruction" not in capsys.readouterr().out
    assert not os.path.exists(os.path.join(other, "eval.json"))
    assert os.path.exists(os.path.join(tok, "eval.json"))
    # resumed without an eval: an older call's eval.json no longer describes the state
    with open(os.path.join(other, "eval.json"), "w") as f:
        json.dump({"step": 2}, f)
    assert main(["tokenizer", "train", "--config", "experiments/tokenizer_ci_tiny.py", "--data", ds,
                 "--workdir", other, "--no-progress", "--steps", "2", "--no-eval",
                 "--set", "tokenizer.num_codes=64"]) == 0  # fmt: skip
    assert not os.path.exists(os.path.join(other, "eval.json"))
    assert (
        main(["generate", "x", "--workdir", lm, "--tokenizer", other, "--out", str(tmp_path / "g")])
        == 2
    )
    assert "was trained on 5 x 32" in capsys.readouterr().err


# full suite only: tests/test_lm_model.py checks chunked decoding against one-shot decoding
@pytest.mark.slow
def test_streamed_motion_equals_one_shot_generation(pipeline):
    import jax

    from hvla_jax.lm.generation import (
        decoder_lookahead_frames,
        generate_motion,
        stream_joints,
        stream_motion,
    )
    from hvla_jax.lm.runner import load_lm
    from hvla_jax.tokenizer import api
    from hvla_jax.tokenizer.runner import load_tokenizer

    _, _, tok_dir, _, lm_dir = pipeline
    lm, tok = load_lm(lm_dir), load_tokenizer(tok_dir)
    key = jax.random.PRNGKey(3)
    whole = generate_motion(lm, "a person walks", key, min_steps=12, max_steps=12)
    chunks = list(stream_motion(lm, "a person walks", key, chunk_steps=5, min_steps=12,
                                max_steps=12))  # fmt: skip
    assert [len(c) for c in chunks] == [5, 5, 2]
    np.testing.assert_array_equal(np.concatenate(chunks), whole)
    frames = list(stream_joints(tok, chunks))
    joined = np.concatenate(frames)
    assert joined.shape == (48, 15, 3) and np.isfinite(joined).all()
    # 5 steps in, the decoder's look-ahead held back (15 frames for this tokenizer's shape)
    assert len(frames[0]) == 5 * tok.frames_per_token - decoder_lookahead_frames(tok.cfg)
    # every frame handed out is the whole decode's, not only the last decode's tail
    np.testing.assert_allclose(joined, api.decode(tok, whole), atol=1e-4)
    # caption guidance (the twin prompt has its caption emptied) streams the same way
    guided = generate_motion(lm, "a person walks", key, min_steps=12, max_steps=12, guidance=3.0)
    streamed = np.concatenate(list(stream_motion(lm, "a person walks", key, chunk_steps=5,
                                                 min_steps=12, max_steps=12, guidance=3.0)))  # fmt: skip
    assert guided.shape == (12, 5)  # (this 15-step model hardly reads its caption)
    np.testing.assert_array_equal(streamed, guided)
    # guidance on the first 2 token steps: generate_motion and streaming drop the twins
    # after them; the tokens are the same
    first = generate_motion(lm, "a person walks", key, min_steps=12, max_steps=12, guidance=3.0,
                            guidance_steps=2)  # fmt: skip
    streamed = np.concatenate(list(stream_motion(lm, "a person walks", key, chunk_steps=5,
                                                 min_steps=12, max_steps=12, guidance=3.0,
                                                 guidance_steps=2)))  # fmt: skip
    assert first.shape == (12, 5)
    np.testing.assert_array_equal(streamed, first)


def test_stream_joints_decodes_few_lengths(monkeypatch):
    """Streamed decoding pads to bucket_steps (one compiled decoder per bucket, not per
    chunk); the frames handed out still cover the whole answer once, in order."""
    import types

    from hvla_jax.lm.generation import stream_joints
    from hvla_jax.tokenizer import api

    lengths = []

    def fake_decode(tok, tokens):  # frame f of step s holds s: checks the order and coverage
        lengths.append(len(tokens))
        return np.repeat(np.arange(len(tokens), dtype=np.float32), 4)[:, None, None] * np.ones(
            (1, 15, 3), np.float32
        )

    monkeypatch.setattr(api, "decode", fake_decode)
    tok = types.SimpleNamespace(frames_per_token=4, codebook=np.zeros((5, 8, 2)))
    chunks = [np.full((1, 5), i) for i in range(50)]
    frames = np.concatenate(list(stream_joints(tok, chunks, margin_steps=2)))
    np.testing.assert_array_equal(frames[:, 0, 0], np.repeat(np.arange(50), 4))
    assert set(lengths[:-1]) == {16, 32, 48, 64} and lengths[-1] == 50
    lengths.clear()
    list(stream_joints(tok, chunks, margin_steps=2, bucket_steps=1))
    assert len(set(lengths)) == 48  # one per chunk: what bucketing avoids
    with pytest.raises(ValueError, match="bucket_steps"):
        list(stream_joints(tok, chunks, bucket_steps=0))
