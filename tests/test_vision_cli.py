"""Vision fine-tuning end to end on a tiny real pipeline: synthetic clips -> tokenizer -> language
model -> rendered scenes -> adapter training (killed and resumed) -> held-out success table ->
``hvla generate --image``."""

import dataclasses
import json
import os
import re

os.environ.setdefault("MUJOCO_GL", "egl")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from experiments.vision_ci_tiny import get_config  # noqa: E402
from hvla_jax.cli import main  # noqa: E402


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    root = tmp_path_factory.mktemp("visioncli")
    ds, tok, tokens, lm, vis = (str(root / n) for n in ("ds", "tok", "tokens", "lm", "vis"))
    assert main(["data", "synth", "--num-clips", "30", "--seed", "3", "--out", ds,
                 "--workers", "1"]) == 0  # fmt: skip
    assert main(["tokenizer", "train", "--config", "experiments/tokenizer_ci_tiny.py", "--data", ds,
                 "--workdir", tok, "--no-progress", "--steps", "30"]) == 0  # fmt: skip
    assert main(["lm", "data", "--data", ds, "--tokenizer", tok, "--out", tokens,
                 "--no-progress"]) == 0  # fmt: skip
    assert main(["lm", "train", "--config", "experiments/lm_ci_tiny.py", "--tokens", tokens,
                 "--workdir", lm, "--no-progress", "--set", "lm_train.low_quality_steps=10",
                 "--set", "lm_train.high_quality_steps=5"]) == 0  # fmt: skip
    assert main(["vision", "data", "--out", vis, "--train-scenes", "2", "--test-scenes", "1",
                 "--image-size", "32", "--workers", "1", "--no-progress"]) == 0  # fmt: skip
    return root, tok, lm, vis


@pytest.fixture(scope="module")
def cli_run(pipeline):
    """The adapter trained by ``hvla vision train`` (the run the killed one must reproduce)."""
    root, tok, lm, vis = pipeline
    work = str(root / "v_cli")
    assert main(["vision", "train", "--config", "experiments/vision_ci_tiny.py", "--data", vis,
                 "--tokenizer", tok, "--lm", lm, "--workdir", work, "--no-progress"]) == 0  # fmt: skip
    return work


def _cfg(lm, **train):
    cfg = get_config()
    return dataclasses.replace(
        cfg, vision_train=dataclasses.replace(cfg.vision_train, lm=lm, **train)
    )


def test_killed_run_resumes_to_the_same_state_and_keeps_the_lm_frozen(pipeline, cli_run):
    from hvla_jax.lm.runner import load_lm
    from hvla_jax.vision import runner

    root, tok, lm, vis = pipeline
    cfg = _cfg(lm)
    # the uninterrupted run, finished by the CLI: train() loads it instead of training again
    full, _ = runner.train(cfg, vis, tok, cli_run, progress=False, tensorboard=False)
    killed = str(root / "v_killed")
    runner.train(cfg, vis, tok, killed, progress=False, stop_at=10, tensorboard=False)
    resumed, ev = runner.train(cfg, vis, tok, killed, progress=False, tensorboard=False)
    assert int(resumed.step) == int(full.step) == cfg.vision_train.steps
    for a, b in zip(jax.tree.leaves(full.params), jax.tree.leaves(resumed.params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert ev is not None and np.isfinite(ev["loss"])
    base = load_lm(lm).params
    for a, b in zip(jax.tree.leaves(base), jax.tree.leaves(resumed.params["lm"]), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # another adapter config in the same work directory is refused
    other = dataclasses.replace(cfg, vision=dataclasses.replace(cfg.vision, d_model=48))
    with pytest.raises(ValueError, match="vision.d_model"):
        runner.train(other, vis, tok, killed, progress=False, tensorboard=False)


def test_cli_train_eval_and_generate_with_an_image(pipeline, cli_run, tmp_path, capsys):
    root, tok, lm, vis = pipeline
    work = cli_run
    out = str(tmp_path / "table")
    assert main(["eval", "vision", "--workdir", work, "--data", vis, "--tokenizer", tok,
                 "--out", out, "--batch-size", "8", "--no-progress"]) == 0  # fmt: skip
    with open(os.path.join(out, "vision.json")) as f:
        res = json.load(f)
    from hvla_jax.vision.tasks import TASKS

    assert set(res["per_task"]) == set(TASKS)
    assert res["overall"]["vision"]["n"] == len(TASKS)
    assert res["overall"]["language_model"]["n"] == len(TASKS)  # the frozen model, no adapter
    # the scripted motions pass their own criteria (the table's ceiling column)
    assert res["overall"]["scripted"]["rate"] >= 0.85
    md = open(os.path.join(out, "vision.md")).read()
    assert "| kick |" in md and "| kick | foot_distance |" in md
    # each trial keeps what its criterion measured, per column: the reason behind the verdict
    from hvla_jax.vision.tasks import KICK_REACH, TURN_TOLERANCE_DEG

    for t in res["trials"]:
        assert set(t["measures"]) == {c for c in t if c in res["overall"]}
        if t["task"] == "turn_to":
            for c, m in t["measures"].items():
                assert t[c] == (m["facing_error_deg"] <= TURN_TOLERANCE_DEG)
        if t["task"] == "kick" and t["scripted"]:
            assert t["measures"]["scripted"]["foot_distance"] <= KICK_REACH
    assert set(res["measures"]) == set(TASKS)

    # the language model alone (its work directory): the adapter's language_model column
    alone = str(tmp_path / "alone")
    assert main(["eval", "vision", "--workdir", lm, "--data", vis, "--tokenizer", tok,
                 "--out", alone, "--batch-size", "8", "--no-progress"]) == 0  # fmt: skip
    with open(os.path.join(alone, "vision.json")) as f:
        solo = json.load(f)
    assert set(solo["overall"]) == {"scripted", "scripted_tokenized", "language_model"}
    for a, b in zip(res["trials"], solo["trials"], strict=True):
        assert a["language_model"] == b["language_model"]
        assert a["measures"]["language_model"] == b["measures"]["language_model"]
    capsys.readouterr()
    assert main(["eval", "vision", "--workdir", lm, "--data", vis, "--tokenizer", tok,
                 "--out", alone, "--image-guidance", "2", "--no-progress"]) == 2  # fmt: skip
    assert "need a vision adapter" in capsys.readouterr().err

    img = np.load(os.path.join(vis, "test", "images.npy"))[0]
    np.save(tmp_path / "view.npy", img)
    gen = str(tmp_path / "gen")
    assert main(["generate", "kick the ball", "--workdir", work, "--tokenizer", tok, "--image",
                 str(tmp_path / "view.npy"), "--out", gen, "--time", "2s"]) == 0  # fmt: skip
    z = np.load(os.path.join(gen, "motion_00.npz"))
    assert z["joints"].shape == (40, 15, 3) and np.isfinite(z["joints"]).all()

    # guidance on the image: a blank image is its own unconditional twin, so guiding on it
    # changes nothing; a real image under guidance still gives grammatical motion
    from hvla_jax.vision.runner import blank_images, generate_motions
    from hvla_jax.vision_commands import load_pair

    vlm, _ = load_pair(work, tok)
    texts, key = ["kick the ball", "turn to the box"], jax.random.PRNGKey(4)
    blank = blank_images(2, img.shape[0])
    plain = generate_motions(vlm, texts, blank, key, max_steps=6, min_steps=6)
    guided = generate_motions(vlm, texts, blank, key, max_steps=6, min_steps=6,
                              image_guidance=3.0)  # fmt: skip
    for a, b in zip(plain, guided, strict=True):
        np.testing.assert_array_equal(a, b)
    seen = generate_motions(vlm, texts, np.stack([img, img]), key, max_steps=6, min_steps=6,
                            image_guidance=3.0)  # fmt: skip
    assert [m.shape for m in seen] == [(6, 5), (6, 5)]
    # guidance on the first 2 token steps: one-shot generation and streaming both drop the
    # twins (and their visual tokens, on the context's own batch axis) after them, in the
    # middle of a chunk when streaming; the tokens are the same
    from hvla_jax.lm import decode
    from hvla_jax.lm.generation import generate_motion, stream_motion

    ctx = vlm.visual_tokens(img[None])
    opts = dict(max_steps=6, min_steps=6, context=ctx, guidance=3.0, guidance_steps=2)
    once = generate_motion(vlm, "kick the ball", key, **opts)
    dropped = []
    real_drop = decode.drop_twins

    def drop(state, axis=0):
        out = real_drop(state, axis)
        dropped.append((int(state.step), state.last.shape[0], out.last.shape[0]))
        return out

    decode.drop_twins = drop
    try:
        streamed = np.concatenate(list(stream_motion(vlm, "kick the ball", key, chunk_steps=3,
                                                     **opts)))  # fmt: skip
    finally:
        decode.drop_twins = real_drop
    assert once.shape == (6, 5)
    np.testing.assert_array_equal(once, streamed)
    # once, after the open tag and 2 token steps of 5 parts, from 2 rows to 1
    assert dropped == [(1 + 2 * 5, 2, 1)]

    # the language_model column's model is the language model the adapter was trained on
    from hvla_jax.lm.runner import load_lm
    from hvla_jax.vision.evaluate import language_model_of

    opts = dict(max_steps=6, min_steps=6)
    np.testing.assert_array_equal(generate_motion(language_model_of(vlm), "kick", key, **opts),
                                  generate_motion(load_lm(lm), "kick", key, **opts))  # fmt: skip

    capsys.readouterr()
    np.save(tmp_path / "bad.npy", np.zeros((32, 20, 3), np.uint8))
    assert main(["generate", "kick", "--workdir", work, "--tokenizer", tok, "--image",
                 str(tmp_path / "bad.npy"), "--out", gen]) == 2  # fmt: skip
    assert "square RGB image" in capsys.readouterr().err
    assert main(["eval", "vision", "--workdir", work, "--data", vis, "--tokenizer", tok,
                 "--out", out, "--guidance", "2", "--image-guidance", "2"]) == 2  # fmt: skip
    assert "--guidance and --image-guidance" in capsys.readouterr().err
    assert main(["eval", "vision", "--workdir", work, "--data", vis, "--tokenizer", tok,
                 "--out", out, "--image-guidance", "-1"]) == 2  # fmt: skip
    assert "--image-guidance -1.0: expected a weight of at least 0" in capsys.readouterr().err
    assert main(["eval", "vision", "--workdir", work, "--data", vis, "--tokenizer", tok,
                 "--out", out, "--temperature", "-0.5"]) == 2  # fmt: skip
    assert "--temperature -0.5: expected >= 0" in capsys.readouterr().err
    assert main(["vision", "train", "--config", "experiments/vision_ci_tiny.py", "--data",
                 str(tmp_path / "nowhere"), "--tokenizer", tok, "--lm", lm, "--workdir",
                 str(tmp_path / "w2"), "--no-progress"]) == 2  # fmt: skip
    assert "nowhere" in capsys.readouterr().err


def test_measured_quantities_are_medians_over_finite_values():
    from hvla_jax.vision import evaluate as ve

    def row(ok, clear, seconds):
        m = {"foot_clearance": clear, "crossed": 1.0}
        return {"task": "jump_over", "seed": 0, "instruction": "", "scripted": True,
                "scripted_tokenized": ok, "vision": ok, "no_image": False,
                "measures": {"scripted": {"foot_clearance": 0.2, "crossed": 1.0},
                             "scripted_tokenized": m, "vision": m,
                             "no_image": {"foot_clearance": seconds, "crossed": 0.0}}}  # fmt: skip

    res = ve.summarize([row(True, 0.1, None), row(False, None, None), row(True, 0.3, None)])
    med = res["measures"]["jump_over"]
    assert med["vision"]["foot_clearance"] == pytest.approx(0.2)  # the None is left out
    assert med["no_image"]["foot_clearance"] is None  # nothing finite: no median
    assert res["per_task"]["jump_over"]["vision"]["successes"] == 2
    md = ve.markdown(res)
    assert "| jump_over | foot_clearance | 0.2 | 0.2 | 0.2 | — |" in md


# full suite only: tests/test_shipped.py runs `hvla run --scene` with the shipped vision model
@pytest.mark.slow
def test_hvla_run_from_a_scene_writes_the_report(pipeline, cli_run, tmp_path):
    from hvla_jax.run_commands import infer_task

    assert infer_task("kick the ball") == "kick"
    assert infer_task("please wave to the person over there") == "wave"
    root, tok, lm, vis = pipeline
    work = cli_run
    out = str(tmp_path / "run")
    assert main(["run", "kick the ball", "--scene", "5", "--model", work, "--tokenizer", tok,
                 "--out", out, "--time", "2s", "--no-physics"]) == 0  # fmt: skip
    with open(os.path.join(out, "report.json")) as f:
        rep = json.load(f)
    assert rep["scene"]["task"] == "kick" and rep["motion"]["frames"] == 40
    assert rep["motion"]["model"] == "vision"
    assert np.isfinite(rep["retarget"]["keypoint_error_mm_mean"])
    assert isinstance(rep["task_success_motion"]["success"], bool)
    for name in ("index.html", "image.png", "motion.gif", "motion.npz"):
        assert os.path.getsize(os.path.join(out, name)) > 0
    assert "kick the ball" in open(os.path.join(out, "index.html")).read()
    # a text-only model refuses an image
    assert main(["run", "kick the ball", "--scene", "5", "--model", lm, "--tokenizer", tok,
                 "--out", out]) == 2  # fmt: skip


def test_exported_models_load_like_their_work_directories(pipeline, cli_run, tmp_path):
    """``hvla export``: params-only copies that every loader reads as it reads the work
    directory (bit-identical parameters); a vision export refuses another language model."""
    from hvla_jax import shipped
    from hvla_jax.checkpoint import params_fingerprint as fp
    from hvla_jax.errors import CheckpointError
    from hvla_jax.lm.runner import load_lm
    from hvla_jax.tokenizer.runner import load_tokenizer
    from hvla_jax.vision import runner

    root, tok, lm, vis = pipeline
    work = cli_run
    e = {k: str(tmp_path / k) for k in ("tok", "lm", "vision")}
    assert main(["export", "--workdir", tok, "--out", e["tok"]]) == 0
    assert main(["export", "--workdir", lm, "--out", e["lm"]]) == 0
    assert main(["export", "--workdir", work, "--out", e["vision"]]) == 2  # needs --lm
    assert main(["export", "--workdir", work, "--lm", e["lm"], "--out", e["vision"]]) == 0
    assert [shipped.model_kind(d) for d in (tok, lm, work)] == ["tokenizer", "lm", "vision"]
    assert [shipped.model_kind(d) for d in e.values()] == ["tokenizer", "lm", "vision"]
    a, b = load_tokenizer(tok), load_tokenizer(e["tok"])
    assert fp((a.params, a.codebook)) == fp((b.params, b.codebook))
    assert fp(load_lm(lm).params) == fp(load_lm(e["lm"]).params)
    assert fp(runner.load_vision_lm(work).params) == fp(runner.load_vision_lm(e["vision"]).params)
    # no optimiser state: the exports are smaller than one checkpoint of the work directory
    size = lambda d: sum(os.path.getsize(os.path.join(r, f)) for r, _, fs in os.walk(d) for f in fs)  # noqa: E731
    ckpt = os.path.join(lm, "checkpoints")
    last = max((n for n in os.listdir(ckpt) if n.isdigit()), key=int)
    assert size(e["lm"]) < 0.5 * size(os.path.join(ckpt, last))  # no optimiser state
    # a second export into the same folder is refused; so is an adapter on another LM
    assert main(["export", "--workdir", lm, "--out", e["lm"]]) == 2
    meta_path = os.path.join(e["vision"], "export.json")
    with open(meta_path) as f:
        meta = json.load(f)
    with open(meta_path, "w") as f:
        json.dump({**meta, "lm_fingerprint": "0" * 40}, f)
    with pytest.raises(CheckpointError, match="another language model"):
        runner.load_vision_lm(e["vision"])
    with pytest.raises(CheckpointError, match="exported lm, expected a tokenizer"):
        from hvla_jax.checkpoint import restore_export

        restore_export(e["lm"], {}, "tokenizer")


def test_position_pretraining_run_resumes_across_the_boundary(pipeline):
    """vision_train.position_pretrain_steps P: AdamW restarts at the first answer step (its
    count is the answer steps', not the run's), and a run killed at P, or after it, resumes
    to the uninterrupted run's state, optimiser included."""
    from hvla_jax.vision import runner
    from hvla_jax.vision import training as vt

    root, tok, lm, vis = pipeline
    cfg = _cfg(lm, steps=12, position_pretrain_steps=6, position_pretrain_batch_size=4,
               checkpoint_every=3, eval_every=100, log_every=3, blank_image_p=0.3)  # fmt: skip
    cfg = dataclasses.replace(cfg, vision=dataclasses.replace(cfg.vision, position_head=True))
    opts = dict(progress=False, tensorboard=False)
    full, _ = runner.train(cfg, vis, tok, str(root / "p_full"), **opts)
    assert int(full.step) == 12 and int(vt.adam_count(full.opt_state)) == 12 - 6
    killed = str(root / "p_killed")
    runner.train(cfg, vis, tok, killed, stop_at=6, **opts)  # saved at 6: the boundary
    runner.train(cfg, vis, tok, killed, stop_at=9, **opts)  # resumed across it, saved at 9
    resumed, _ = runner.train(cfg, vis, tok, killed, **opts)
    for a, b in zip(jax.tree.leaves(full), jax.tree.leaves(resumed), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_load_image_refuses_what_it_cannot_read_faithfully(tmp_path, capsys):
    """``--image``: 8-bit images, integer arrays 0..255 and float arrays in [0, 1] load; 16-bit
    files, integers above 255, floats outside [0, 1] and transparency are refused, naming the
    file; another size is resized with a warning."""
    from PIL import Image

    from hvla_jax.vision_commands import load_image

    ref = (np.arange(16 * 16 * 3).reshape(16, 16, 3) % 200 + 20).astype(np.uint8)
    f = lambda name: str(tmp_path / name)  # noqa: E731
    Image.fromarray(ref).save(f("rgb.png"))
    np.testing.assert_array_equal(load_image(f("rgb.png"), 16), ref)
    np.save(f("int.npy"), ref.astype(np.int64))
    np.testing.assert_array_equal(load_image(f("int.npy"), 16), ref)
    np.save(f("unit.npy"), ref / 255.0)
    np.testing.assert_array_equal(load_image(f("unit.npy"), 16), ref)
    rgba = np.concatenate([ref, np.full((16, 16, 1), 255, np.uint8)], -1)
    Image.fromarray(rgba, "RGBA").save(f("opaque.png"))
    np.testing.assert_array_equal(load_image(f("opaque.png"), 16), ref)
    assert "warning" not in capsys.readouterr().err

    Image.fromarray(np.full((16, 16), 40000, np.uint16)).save(f("g16.png"))
    np.save(f("u16.npy"), ref.astype(np.uint16) * 257)
    np.save(f("f255.npy"), ref.astype(np.float32))
    np.save(f("nan.npy"), np.full((16, 16, 3), np.nan, np.float32))
    np.save(f("bool.npy"), ref > 100)
    rgba[:4, :, 3] = 0
    Image.fromarray(rgba, "RGBA").save(f("clear.png"))
    np.save(f("clear.npy"), rgba)
    for name, why in [("g16.png", r"a 16/32-bit integer image \(mode I;16\); expected 8 bits"),
                      ("u16.npy", r"uint16 values 5140\.\.56283; expected integers 0\.\.255"),
                      ("f255.npy", r"float32 values 20\.\.219; .*floats in \[0, 1\]"),
                      ("nan.npy", r"float32 values nan\.\.nan"), ("bool.npy", "dtype bool"),
                      ("clear.png", "64 of 256 pixels are transparent"),
                      ("clear.npy", "64 of 256 pixels are transparent")]:  # fmt: skip
        with pytest.raises(ValueError, match=f"--image {re.escape(f(name))}: {why}"):
            load_image(f(name), 16)
    np.save(f("small.npy"), ref[:8, :8])
    assert load_image(f("small.npy"), 16).shape == (16, 16, 3)
    err = capsys.readouterr().err
    assert f"warning: --image {f('small.npy')}: 8 x 8 px, resized" in err and "16 x 16" in err


def test_resume_with_another_grad_clip_is_refused(tmp_path):
    """vision_train.grad_clip changes every update: a resume must keep it."""
    from hvla_jax import config as cfg_lib
    from hvla_jax.checkpoint import Checkpointer
    from hvla_jax.errors import CheckpointError
    from hvla_jax.vision import runner

    cfg = cfg_lib.Config()
    first = cfg_lib.to_dict(cfg)
    Checkpointer(str(tmp_path), first, must_match=runner.MUST_MATCH).close()
    other = dataclasses.replace(
        cfg, vision_train=dataclasses.replace(cfg.vision_train, grad_clip=0.5)
    )
    with pytest.raises(CheckpointError, match="vision_train.grad_clip: checkpoint 1.0, this run"):
        Checkpointer(str(tmp_path), cfg_lib.to_dict(other), must_match=runner.MUST_MATCH)
    Checkpointer(str(tmp_path), first, must_match=runner.MUST_MATCH).close()  # the same: fine


def test_loading_a_language_model_export_as_a_vision_adapter_says_so(tmp_path):
    from hvla_jax import config as cfg_lib
    from hvla_jax.errors import CheckpointError
    from hvla_jax.vision import runner

    with open(tmp_path / "config.json", "w") as fh:
        json.dump(cfg_lib.to_dict(cfg_lib.Config()), fh)
    with open(tmp_path / "export.json", "w") as fh:
        json.dump({"version": 1, "kind": "lm", "source": "runs/lm", "step": 3}, fh)
    with pytest.raises(CheckpointError, match="is an exported language model .* not a vision"):
        runner.load_vision_lm(str(tmp_path))
