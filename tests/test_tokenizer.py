"""The compositional motion tokenizer: quantiser, model, training, resumption, API, errors."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from data_pipelines.dataset import write_dataset
from hvla_jax import config as C
from hvla_jax import skeleton as S
from hvla_jax.clip import make_clip
from hvla_jax.errors import CheckpointError, MotionDataError
from hvla_jax.tokenizer import api, runner
from hvla_jax.tokenizer import quantizer as vq
from hvla_jax.tokenizer import training as T
from tests.conftest import turning_walk

TINY = C.TokenizerConfig(num_codes=32, code_dim=16, width=32, depth=1)
TINY_TRAIN = C.TokenizerTrainConfig(
    steps=60, batch_size=8, window=32, learning_rate=2e-3, warmup_steps=5,
    log_every=30, eval_every=60, checkpoint_every=20,
)  # fmt: skip


def tiny_config(**train_overrides) -> C.Config:
    return C.Config(
        tokenizer=TINY, tokenizer_train=dataclasses.replace(TINY_TRAIN, **train_overrides)
    )


def _waving_walk(i):
    j = turning_walk(60 + 8 * (i % 5), start_yaw=0.3 * i)
    t = np.arange(j.shape[0]) / 20.0
    j[:, S.LEFT_HAND, 2] += 0.3 * (i % 3) * np.sin(2 * np.pi * (0.5 + 0.2 * i) * t)
    return j


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("tokds") / "ds"
    clips = [
        make_clip(_waving_walk(i), 20.0, meta={"split_random": "test" if i % 5 == 0 else "train"})
        for i in range(25)
    ]
    write_dataset(clips, path, source="test", fps=20.0, progress=False)
    return str(path)


@pytest.fixture(scope="module")
def trained(dataset, tmp_path_factory):
    workdir = str(tmp_path_factory.mktemp("tokrun"))
    state, ev = runner.train(tiny_config(), dataset, workdir, progress=False, tensorboard=False)
    return workdir, state, ev


# ---------------------------------------------------------------------------- quantiser


def test_nearest_codes_match_brute_force():
    rng = np.random.default_rng(0)
    z = rng.normal(size=(3, 50, 4)).astype(np.float32)
    cb = rng.normal(size=(3, 7, 4)).astype(np.float32)
    idx = np.asarray(vq.nearest_codes(jnp.asarray(z), jnp.asarray(cb)))
    ref = np.linalg.norm(z[:, :, None] - cb[:, None], axis=-1).argmin(-1)
    np.testing.assert_array_equal(idx, ref)
    zst, idx2, zq = vq.quantize(jnp.asarray(z), jnp.asarray(cb))
    np.testing.assert_allclose(zst, np.take_along_axis(cb, ref[..., None], 1), atol=1e-6)
    # straight-through: d(sum z_st)/dz = 1
    g = jax.grad(lambda z: vq.quantize(z, jnp.asarray(cb))[0].sum())(jnp.asarray(z))
    np.testing.assert_allclose(g, 1.0)


def test_ema_update_moves_codes_to_the_mean_of_their_assignments():
    cb = jnp.array([[[0.0, 0.0], [10.0, 10.0]]])
    state = vq.VQState(cb, jnp.ones((1, 2)), cb, jnp.full((1, 2), 0.5))
    z = jnp.array([[[1.0, 0.0], [3.0, 0.0], [9.0, 11.0]]])
    idx = vq.nearest_codes(z, cb)
    new = vq.ema_update(state, z, idx, decay=0.0, eps=0.0)
    np.testing.assert_allclose(new.codebook[0], [[2.0, 0.0], [9.0, 11.0]], atol=1e-5)
    np.testing.assert_allclose(new.usage[0], [2 / 3, 1 / 3], atol=1e-6)


def test_dead_codes_restart_from_encoder_outputs_and_live_ones_stay():
    cb = jnp.arange(8.0).reshape(1, 4, 2)
    usage = jnp.array([[0.5, 0.0, 0.5, 0.0]])
    state = vq.VQState(cb, jnp.ones((1, 4)), cb, usage)
    z = jnp.full((1, 6, 2), 100.0) + jnp.arange(6.0)[None, :, None]
    new = vq.restart_dead_codes(state, z, jax.random.PRNGKey(0), threshold=0.1)
    np.testing.assert_array_equal(new.codebook[0, [0, 2]], cb[0, [0, 2]])
    assert (new.codebook[0, [1, 3]] >= 100).all()  # taken from z
    assert float(vq.dead_fraction(state, 0.1)[0]) == 0.5
    assert float(vq.dead_fraction(new, 0.1)[0]) == 0.0


def test_dead_codes_restart_as_distinct_rows_of_the_encoder_outputs():
    # every code dead and exactly K rows to draw from: each row is used once (with
    # replacement, 64 draws from 64 rows repeat one with probability 1 - 64!/64^64 ~ 1)
    k = 64
    cb = jnp.zeros((2, k, 3))
    state = vq.VQState(cb, jnp.ones((2, k)), cb, jnp.zeros((2, k)))
    z = jnp.stack([jnp.arange(k * 3.0).reshape(k, 3), -jnp.arange(k * 3.0).reshape(k, 3)])
    new = vq.restart_dead_codes(state, z, jax.random.PRNGKey(0), threshold=0.1)
    for part in range(2):
        rows = {tuple(r) for r in np.asarray(new.codebook[part]).tolist()}
        assert rows == {tuple(r) for r in np.asarray(z[part]).tolist()}
    # fewer rows than codes: with replacement, every code still restarts from z
    few = vq.restart_dead_codes(state, z[:, :5], jax.random.PRNGKey(1), threshold=0.1)
    assert {tuple(r) for r in np.asarray(few.codebook[0]).tolist()} <= {
        tuple(r) for r in np.asarray(z[0, :5]).tolist()
    }


def test_perplexity():
    assert float(vq.perplexity(jnp.arange(8)[None], 8)[0]) == pytest.approx(8.0)
    assert float(vq.perplexity(jnp.zeros((1, 8), jnp.int32), 8)[0]) == pytest.approx(1.0)


# ---------------------------------------------------------------------------- model


def test_stream_shapes_and_stacked_parameters():
    x = jnp.zeros((2, 16, 93))
    st = T.init_state(TINY, TINY_TRAIN, np.random.default_rng(0).normal(size=(2, 16, 93)),
                      jax.random.PRNGKey(0))  # fmt: skip
    assert st.vq.codebook.shape == (5, 32, 16)
    # one encoder per part: every parameter leaf is stacked over the 5 parts
    assert all(leaf.shape[0] == 5 for leaf in jax.tree_util.tree_leaves(st.params))
    recon, z, idx, _ = T.forward(TINY, st.params, st.vq, x)
    assert recon.shape == (2, 16, 93) and z.shape == (5, 2, 4, 16) and idx.shape == (5, 2, 4)
    # the codebooks are not parameters: the optimiser never touches them
    assert not any("codebook" in str(p) for p, _ in jax.tree_util.tree_leaves_with_path(st.params))


@pytest.mark.parametrize("cross", [False, True])
def test_both_stream_implementations_are_the_same_network(cross):
    """One parameter tree, one function: the einsum weights drive the vmap network exactly."""
    x = jax.random.normal(jax.random.PRNGKey(2), (5, 2, 16, 19))
    models = {
        i: T.make_model(dataclasses.replace(TINY, stream_impl=i, cross_part=cross))
        for i in ("vmap", "einsum")
    }
    pe = models["einsum"].init(jax.random.PRNGKey(0), x)["params"]
    pv = models["vmap"].init(jax.random.PRNGKey(0), x)["params"]
    shapes = lambda p: jax.tree_util.tree_map(lambda a: a.shape, p)
    assert shapes(pe) == shapes(pv)
    ye = models["einsum"].apply({"params": pe}, x)
    yv = models["vmap"].apply({"params": pe}, x)
    np.testing.assert_allclose(np.asarray(ye), np.asarray(yv), atol=1e-4)


def test_whole_body_baseline_has_one_codebook_of_the_same_budget():
    wb = dataclasses.replace(TINY, layout="whole_body")
    st = T.init_state(wb, TINY_TRAIN, np.random.default_rng(0).normal(size=(4, 16, 93)),
                      jax.random.PRNGKey(0))  # fmt: skip
    assert st.vq.codebook.shape == (1, 5 * 32, 16)
    recon, z, _, _ = T.forward(wb, st.params, st.vq, jnp.zeros((1, 16, 93)))
    assert recon.shape == (1, 16, 93) and z.shape == (1, 1, 4, 16)


@pytest.mark.parametrize("impl", ["vmap", "einsum"])
@pytest.mark.parametrize("cross", [False, True])
def test_cross_part_option_lets_a_decoder_see_other_parts(cross, impl):
    cfg = dataclasses.replace(TINY, cross_part=cross, stream_impl=impl)
    model = T.make_model(cfg)
    zq = jax.random.normal(jax.random.PRNGKey(1), (5, 1, 4, 16))
    params = model.init(jax.random.PRNGKey(0), jnp.zeros((5, 1, 16, 19)))["params"]
    out = model.apply({"params": params}, zq, method="decode")
    zq2 = zq.at[3].add(1.0)  # change the left arm's latent only
    out2 = model.apply({"params": params}, zq2, method="decode")
    changed = np.abs(np.asarray(out2 - out)).max(axis=(1, 2, 3))
    assert changed[3] > 0
    if cross:
        assert changed[0] > 0  # the left leg's decoder saw the arm
    else:
        assert (changed[[0, 1, 2, 4]] == 0).all()


# ---------------------------------------------------------------------------- training


def test_training_runs_to_its_last_step_and_reports_every_metric(trained):
    workdir, state, ev = trained
    assert int(state.step) == 60
    for key in ("mpjpe_mm", "pa_mpjpe_mm", "accel_err_mm_s2", "perplexity/left_arm"):
        assert key in ev
    import json

    saved = json.loads(open(f"{workdir}/config.json").read())
    assert saved["tokenizer"]["num_codes"] == 32


def test_loss_goes_down_on_tiny_data(dataset, tmp_path):
    from data_pipelines.dataset import MotionDataset
    from data_pipelines.windows import FeatureWindows

    ds = MotionDataset(dataset)
    w = FeatureWindows(ds, window=32)
    st = T.init_state(TINY, TINY_TRAIN, w.batch(0, 10**6, 8), jax.random.PRNGKey(0))
    step = T.make_train_step(TINY, TINY_TRAIN, ds.stats, ds.fps)
    losses = []
    for i in range(60):
        st, m = step(st, jnp.asarray(w.batch(0, i, 8)))
        losses.append(float(m["loss"]))
    assert np.mean(losses[-10:]) < 0.6 * np.mean(losses[:5])


def test_position_loss_has_finite_gradients_where_reconstruction_is_exact():
    target = jnp.asarray(np.random.default_rng(0).normal(size=(2, 8, 15, 3)), jnp.float32)
    pred = target.at[:, 0].add(0.01)  # frame 0 off by 1 cm per axis, the rest exact
    g = jax.grad(T.position_error)(pred, target)
    assert np.isfinite(np.asarray(g)).all()
    assert float(T.position_error(pred, target)) == pytest.approx(0.01 * 3**0.5 / 8, rel=1e-3)
    cfg = dataclasses.replace(TINY, position_weight=1.0)
    x = jnp.asarray(np.random.default_rng(0).normal(size=(2, 16, 93)), jnp.float32)
    st = T.init_state(cfg, TINY_TRAIN, x, jax.random.PRNGKey(0))
    # jitted: op by op, this gradient took 37 s on a 2-core CPU
    loss = lambda p: T.loss_fn(p, st.vq, x, cfg, jnp.zeros(93), jnp.ones(93), 20.0)[0]  # noqa: E731
    grads = jax.jit(jax.grad(loss))(st.params)
    assert all(np.isfinite(np.asarray(a)).all() for a in jax.tree_util.tree_leaves(grads))


# full suite only: the SIGKILL test below checks the same resume, with a real kill
@pytest.mark.slow
def test_a_killed_run_resumes_to_the_same_state(dataset, tmp_path):
    cfg = tiny_config(steps=8, checkpoint_every=3, eval_every=1000, log_every=1000)
    straight, _ = runner.train(cfg, dataset, str(tmp_path / "a"), progress=False, tensorboard=False)
    runner.train(cfg, dataset, str(tmp_path / "b"), progress=False, stop_at=5, tensorboard=False)
    # "killed" after step 5: the latest checkpoint is step 3; resuming redoes 4..8
    resumed, _ = runner.train(cfg, dataset, str(tmp_path / "b"), progress=False, tensorboard=False)
    assert int(resumed.step) == 8
    for a, b in zip(jax.tree_util.tree_leaves(straight), jax.tree_util.tree_leaves(resumed),
                    strict=True):  # fmt: skip
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_resuming_with_another_config_is_refused(dataset, trained):
    workdir, _, _ = trained
    other = C.Config(tokenizer=dataclasses.replace(TINY, num_codes=64), tokenizer_train=TINY_TRAIN)
    with pytest.raises(CheckpointError, match=r"tokenizer\.num_codes: checkpoint 32, this run 64"):
        runner.train(other, dataset, workdir, progress=False)
    with pytest.raises(CheckpointError, match="another config"):
        runner.load_tokenizer(workdir, expect=other)
    # a longer schedule would bend the resumed run's cosine decay onto another curve
    with pytest.raises(
        CheckpointError, match=r"tokenizer_train\.steps: checkpoint 60, this run 120"
    ):
        runner.train(tiny_config(steps=120), dataset, workdir, progress=False, tensorboard=False)


def test_resuming_on_other_data_is_refused(dataset, tmp_path):
    other = tmp_path / "other"
    clips = [make_clip(_waving_walk(i + 7), 20.0, meta={"split_random": "train"})
             for i in range(6)]  # fmt: skip
    write_dataset(clips, other, source="test", fps=20.0, progress=False)
    cfg = tiny_config(steps=6, checkpoint_every=3, eval_every=1000, log_every=1000)
    workdir = str(tmp_path / "run")
    runner.train(cfg, dataset, workdir, progress=False, stop_at=4, tensorboard=False)
    with pytest.raises(CheckpointError, match=f"other data.*--data {other}"):
        runner.train(cfg, str(other), workdir, progress=False, tensorboard=False)
    state, _ = runner.train(cfg, dataset, workdir, progress=False, tensorboard=False)
    assert int(state.step) == 6  # the same data resumes


def test_a_run_resumes_with_the_other_stream_implementation(dataset, tmp_path):
    # vmap and einsum are one network on one parameter tree: a run started with one resumes
    # with the other (experiments/tokenizer_default.py switched to einsum on 2026-12-25)
    def cfg(impl):
        return C.Config(
            tokenizer=dataclasses.replace(TINY, stream_impl=impl),
            tokenizer_train=dataclasses.replace(
                TINY_TRAIN, steps=6, checkpoint_every=3, eval_every=1000, log_every=1000
            ),
        )

    workdir = str(tmp_path / "run")
    runner.train(cfg("vmap"), dataset, workdir, progress=False, stop_at=4, tensorboard=False)
    state, _ = runner.train(cfg("einsum"), dataset, workdir, progress=False, tensorboard=False)
    assert int(state.step) == 6
    tok = runner.load_tokenizer(workdir, expect=cfg("vmap"))
    assert tok.cfg.stream_impl == "einsum"  # the config it last ran with
    # what the tokens mean is still compared
    other = dataclasses.replace(cfg("vmap"), tokenizer=dataclasses.replace(TINY, num_codes=64))
    with pytest.raises(CheckpointError, match=r"tokenizer\.num_codes"):
        runner.load_tokenizer(workdir, expect=other)
    with pytest.raises(CheckpointError, match=r"tokenizer\.num_codes"):
        runner.train(other, dataset, workdir, progress=False, tensorboard=False)


def test_expect_accepts_a_tokenizer_saved_before_the_newer_loss_fields():
    # the shipped tokenizer's config.json predates heading_weight, root_relative_weight, ...:
    # expecting the config it describes (those fields at their defaults) is no difference
    import json
    import os

    from hvla_jax import shipped

    path = shipped.path("tokenizer")
    with open(os.path.join(path, "config.json")) as f:
        saved = json.load(f)
    assert "root_relative_weight" not in saved["tokenizer"]
    expect = C.from_dict(C.Config, saved)
    assert runner.load_tokenizer(path, expect=expect).cfg.num_codes == expect.tokenizer.num_codes
    moved = dataclasses.replace(
        expect, tokenizer=dataclasses.replace(expect.tokenizer, root_relative_weight=1.0)
    )
    with pytest.raises(CheckpointError, match="root_relative_weight"):
        runner.load_tokenizer(path, expect=moved)


def test_loading_a_tokenizer_writes_nothing_in_its_folder(trained):
    import os

    workdir, _, _ = trained

    def snapshot():
        return {
            os.path.join(d, n): os.stat(os.path.join(d, n)).st_mtime_ns
            for d, _, names in os.walk(workdir)
            for n in names
        }

    before = snapshot()
    runner.load_tokenizer(workdir)
    assert snapshot() == before  # a model in a read-only folder loads


def test_restarted_codes_are_summed_over_each_logging_interval(dataset, tmp_path, monkeypatch):
    """A restart resets a code's usage, so a code that stays unused is found dead on one step
    in some hundred: the logged count is the sum over the interval, not one step's."""
    from data_pipelines.dataset import MotionDataset
    from data_pipelines.windows import FeatureWindows

    logged = {}
    real = runner.make_progress_fn

    def capture(*args, **kwargs):
        fn, close = real(*args, **kwargs)

        def progress(step, metrics):
            logged.setdefault(step, {}).update(metrics)
            fn(step, metrics)

        return progress, close

    monkeypatch.setattr(runner, "make_progress_fn", capture)
    fast = dataclasses.replace(TINY, ema_decay=0.5)  # unused codes die within a few steps
    cfg = C.Config(tokenizer=fast, tokenizer_train=dataclasses.replace(
        TINY_TRAIN, steps=12, log_every=6, eval_every=1000, checkpoint_every=1000))  # fmt: skip
    runner.train(cfg, dataset, str(tmp_path / "run"), progress=False, tensorboard=False)
    # the same steps by hand
    ds = MotionDataset(dataset)
    w = FeatureWindows(ds, window=32, split="train", stats=ds.stats)
    tcfg = cfg.tokenizer_train
    st = T.init_state(fast, tcfg, jnp.asarray(w.batch(tcfg.seed, runner.INIT_BATCH, 8)),
                      jax.random.PRNGKey(tcfg.seed))  # fmt: skip
    step = T.make_train_step(fast, tcfg, ds.stats, ds.fps)
    per_step = []
    for i in range(12):
        st, m = step(st, jnp.asarray(w.batch(tcfg.seed, i, 8)))
        per_step.append(float(m["restarted_codes/left_arm"]))
    assert sum(per_step) > 0
    for end in (6, 12):
        assert logged[end]["train/restarted_codes/left_arm"] == pytest.approx(
            sum(per_step[end - 6 : end])
        )


def test_short_held_out_clips_are_left_out_of_evaluation(tmp_path):
    from hvla_jax.tokenizer.evaluate import evaluate

    path = tmp_path / "ds"
    clips = [make_clip(_waving_walk(i), 20.0, meta={"split_random": "train"}) for i in range(6)]
    clips.append(make_clip(_waving_walk(0), 20.0, meta={"split_random": "test"}))
    clips.append(make_clip(_waving_walk(1)[:3], 20.0, meta={"split_random": "test"}))
    write_dataset(clips, path, source="test", fps=20.0, progress=False)
    cfg = tiny_config(steps=4, eval_every=2, log_every=1000, checkpoint_every=1000)
    state, ev = runner.train(cfg, str(path), str(tmp_path / "run"), progress=False,
                             tensorboard=False)  # fmt: skip
    assert ev["clips"] == 1  # the 3-frame clip (under one token) is not scored
    tok = runner.to_tokenizer(state, TINY, __import__("data_pipelines.dataset").dataset
                              .MotionDataset(str(path)).stats, 20.0)  # fmt: skip
    with pytest.raises(MotionDataError, match=r"clips\[1\]: 3 frames, fewer than one token"):
        evaluate(tok, [_waving_walk(0), _waving_walk(1)[:3]])


def test_data_fields_the_features_do_not_honour_are_refused(dataset, tmp_path):
    for field, value in (("contact_speed", 10.0), ("canonicalize", False)):
        cfg = dataclasses.replace(tiny_config(), data=dataclasses.replace(C.DataConfig(),
                                                                          **{field: value}))  # fmt: skip
        with pytest.raises(ValueError, match=f"data.{field}"):
            runner.train(cfg, dataset, str(tmp_path / field), progress=False, tensorboard=False)


# ---------------------------------------------------------------------------- API


def test_encode_decode_shapes_and_quality(trained):
    workdir, _, _ = trained
    tok = runner.load_tokenizer(workdir)
    joints = _waving_walk(3)[:61]  # not a multiple of 4 frames
    tokens = api.encode(tok, joints)
    assert tokens.shape == (16, 5) and tokens.dtype == np.int32
    assert ((tokens >= 0) & (tokens < 32)).all()
    out = api.decode(tok, tokens)
    assert out.shape == (64, 15, 3)
    rec = api.reconstruct(tok, joints)
    assert rec.shape == joints.shape
    # a tiny model after 60 steps: far from perfect, but far better than the mean pose
    from hvla_jax.clip import canonicalize
    from hvla_jax.metrics import mpjpe

    assert float(mpjpe(rec, canonicalize(joints))) < 150.0


def _part_joints(part):
    return list(S.PART_JOINTS[S.part_index(part)])


@pytest.mark.parametrize("edit", ["replace", "mask"])
def test_editing_one_part_changes_it_and_leaves_the_others(trained, edit):
    workdir, _, _ = trained
    tok = runner.load_tokenizer(workdir)
    walk = api.encode(tok, _waving_walk(0))
    arm = S.part_index("left_arm")
    if edit == "replace":
        # a donor whose left-arm codes are the codebook entries farthest from the walk's
        cb = np.asarray(tok.codebook[arm])
        far = np.linalg.norm(cb[:, None] - cb[None], axis=-1).argmax(-1)
        donor = api.encode(tok, _waving_walk(7))[:5]
        donor[:, arm] = far[walk[: len(donor), arm]]
        edited = api.replace_part(tok, walk, donor, "left_arm")
        np.testing.assert_array_equal(edited[:, arm], np.resize(donor[:, arm], walk.shape[0]))
    else:
        edited = api.mask_part(tok, walk, "left_arm")
        assert (edited[:, arm] == api.MASK).all()
    np.testing.assert_array_equal(np.delete(edited, arm, axis=1), np.delete(walk, arm, axis=1))
    a, b = api.decode(tok, walk), api.decode(tok, edited)
    arm_joints = _part_joints("left_arm")
    others = [j for j in range(15) if j not in arm_joints]
    np.testing.assert_allclose(a[:, others], b[:, others], atol=1e-6)
    assert np.abs(a[:, arm_joints] - b[:, arm_joints]).max() > 0.01  # > 1 cm somewhere


def test_edit_leakage_is_zero_without_cross_part_and_not_with_it(trained):
    # experiments/tokenizer_edit_leakage.py: what a part swap moves in the other parts
    from experiments.tokenizer_edit_leakage import leakage
    from hvla_jax import features as F

    workdir, _, _ = trained
    tok = runner.load_tokenizer(workdir)
    pairs = [(_waving_walk(0), _waving_walk(3)), (_waving_walk(1), _waving_walk(7))]
    moved = leakage(tok, pairs, ["left_arm"])
    assert moved["left_arm"] > 1.0  # mm
    for part in ("left_leg", "right_leg", "torso", "right_arm"):
        assert moved[part] < 1e-3, part
    # every decoder reads every part's latents: the swap moves the other parts too
    cross = dataclasses.replace(tok.cfg, cross_part=True)
    x0 = jax.random.normal(jax.random.PRNGKey(1), (8, TINY_TRAIN.window, F.FEATURE_DIM))
    state = T.init_state(cross, TINY_TRAIN, x0, jax.random.PRNGKey(0))
    tok_cross = tok.replace(params=state.params, codebook=state.vq.codebook, cfg=cross)
    moved = leakage(tok_cross, pairs, ["left_arm"])
    assert min(moved[p] for p in ("left_leg", "right_leg", "torso", "right_arm")) > 1e-2


def test_error_by_part_agrees_with_the_eval_and_finds_a_lifted_pelvis(trained, dataset):
    # experiments/tokenizer_error_by_part.py
    from data_pipelines.dataset import MotionDataset
    from experiments.tokenizer_error_by_part import error_by_part
    from hvla_jax.tokenizer.evaluate import evaluate, reconstruct_batch

    workdir, _, _ = trained
    tok = runner.load_tokenizer(workdir)
    clips = runner.eval_clips(MotionDataset(dataset), "test", "split_random", 5, min_frames=8)
    recon, targets, _ = reconstruct_batch(tok, clips)
    std = np.asarray(tok.std, np.float64)
    out = error_by_part(recon, targets, tok.fps, std)
    assert out["mpjpe_root_mm"] == pytest.approx(evaluate(tok, clips)["mpjpe_root_mm"], rel=1e-3)
    assert out["mpjpe_root_mm"] > 1.0
    exact = error_by_part(targets, targets, tok.fps, std)
    assert exact["mpjpe_root_mm"] == 0 and exact["pelvis_height_error_mm"] == 0
    assert max(exact["feature_mse_per_stream"].values()) < 1e-9
    # the pelvis 1 cm too high, the rest exact: 10 mm of height error, every other joint
    # 10 mm off root-relative (14 of 15 joints), none once the true height is put back
    lifted = [t.copy() for t in targets]
    for t in lifted:
        t[:, S.ROOT, 2] += 0.01
    out = error_by_part(lifted, targets, tok.fps, std)
    assert out["pelvis_height_error_mm"] == pytest.approx(10.0, rel=1e-3)
    assert out["mpjpe_root_mm"] == pytest.approx(10.0 * 14 / 15, rel=1e-3)
    assert out["mpjpe_root_true_pelvis_height_mm"] == pytest.approx(0.0, abs=1e-6)
    # the body turned about its pelvis by a * t at frame t: the heading error's mean is the
    # mean of a * t, the local (heading-frame) positions stay exact
    a = 0.002  # rad a frame
    turned = []
    for t in targets:
        th = a * np.arange(t.shape[0])
        c, s_ = np.cos(th)[:, None], np.sin(th)[:, None]
        rel = t - t[:, S.ROOT : S.ROOT + 1]
        x, y = rel[..., 0], rel[..., 1]
        turned.append(t + np.stack([c * x - s_ * y - x, s_ * x + c * y - y, 0 * x], -1))
    out = error_by_part(turned, targets, tok.fps, std)
    frames = sum(t.shape[0] for t in targets)
    want = np.degrees(sum(a * np.arange(t.shape[0]).sum() for t in targets) / frames)
    assert out["heading_error_deg"] == pytest.approx(want, rel=1e-2)
    assert max(out["local_position_mm"].values()) < 0.5
    assert out["mpjpe_root_mm"] > 1.0


def test_batched_metrics_equal_per_clip_frame_weighted_means(trained):
    from hvla_jax import metrics
    from hvla_jax.tokenizer.evaluate import evaluate, reconstruct_batch

    workdir, _, _ = trained
    tok = runner.load_tokenizer(workdir)
    clips = [_waving_walk(1)[:45], _waving_walk(2)]
    ev = evaluate(tok, clips)
    recon, targets, _ = reconstruct_batch(tok, clips)
    n = [t.shape[0] for t in targets]
    ref = sum(float(metrics.mpjpe(r, t)) * k for r, t, k in zip(recon, targets, n, strict=True))
    assert ev["mpjpe_mm"] == pytest.approx(ref / sum(n), rel=1e-4)
    pa = sum(float(metrics.pa_mpjpe(r, t)) * k for r, t, k in zip(recon, targets, n, strict=True))
    assert ev["pa_mpjpe_mm"] == pytest.approx(pa / sum(n), rel=1e-4)
    assert ev["frames"] == sum(n) and ev["clips"] == 2


def test_error_by_length_bins_add_up_to_the_eval(trained, dataset):
    # experiments/tokenizer_error_by_length.py: the bins, weighted by their frames, must give
    # back the eval's own global and root-relative MPJPE
    from data_pipelines.dataset import MotionDataset
    from experiments.tokenizer_error_by_length import by_length
    from hvla_jax.tokenizer.evaluate import evaluate

    workdir, _, _ = trained
    tok = runner.load_tokenizer(workdir)
    ds = MotionDataset(dataset)
    clips = [ds.joints(i) for i in range(len(ds))]
    clips = [c for c in clips if c.shape[0] >= tok.frames_per_token]
    bins = by_length(tok, clips, [0, 70, 85, 10_000])
    assert len(bins) >= 2  # the clips span more than one bin
    ev = evaluate(tok, clips)
    assert sum(b["clips"] for b in bins) == len(clips)
    frames = np.array([b["frames"] for b in bins])
    assert frames.sum() == ev["frames"]
    for key in ("mpjpe_mm", "mpjpe_root_mm"):
        got = np.average([b[key] for b in bins], weights=frames)
        assert got == pytest.approx(ev[key], rel=1e-4), key


def test_chunked_metrics_equal_one_masked_reduction():
    # evaluate's metrics run a few clips per compiled call; the frame-weighted combination must
    # equal one masked reduction over the whole padded batch, for every metric and any chunk
    from hvla_jax import metrics
    from hvla_jax.tokenizer.evaluate import _frame_weighted, _per_clip_metrics

    rng = np.random.default_rng(0)
    lengths = np.array([9, 4, 12, 7, 12])
    t = rng.normal(size=(5, 12, 15, 3)).astype(np.float32)
    p = t + 0.05 * rng.normal(size=t.shape).astype(np.float32)
    mask = np.arange(12)[None, :] < lengths[:, None]
    p[~mask] = np.nan  # padding must not leak into any figure
    ref = {
        "mpjpe_mm": metrics.mpjpe(p, t, mask=mask),
        "mpjpe_root_mm": metrics.mpjpe(p, t, root_relative=True, mask=mask),
        "pa_mpjpe_mm": metrics.pa_mpjpe(p, t, mask=mask),
        "vel_err_mm_s": metrics.velocity_error(p, t, 20.0, mask=mask),
        "accel_err_mm_s2": metrics.acceleration_error(p, t, 20.0, mask=mask),
    }
    for chunk in (1, 2, 5, 64):
        got = _frame_weighted(_per_clip_metrics(p, t, lengths, 20.0, chunk), lengths)
        assert set(got) == set(ref)
        for k, v in ref.items():
            assert got[k] == pytest.approx(float(v), rel=1e-5), (chunk, k)


def test_whole_body_tokenizer_refuses_part_edits():
    tok = api.MotionTokenizer(
        params={}, codebook=jnp.zeros((1, 4, 2)), mean=jnp.zeros(93), std=jnp.ones(93),
        cfg=dataclasses.replace(TINY, layout="whole_body"),
    )  # fmt: skip
    with pytest.raises(ValueError, match="compositional tokenizer"):
        api.mask_part(tok, np.zeros((3, 1), np.int32), "left_arm")


def test_decode_compiles_one_program_per_length(trained):
    """api.decode is one compiled program: a new token count compiles once, a seen one not at
    all (run op by op, each new length compiled dozens of programs: what made streaming slow)."""
    tok = runner.load_tokenizer(trained[0])
    compiles = []

    def listen(event, duration, **_):
        if event == "/jax/core/compile/backend_compile_duration":
            compiles.append(duration)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        tokens = np.zeros((13, 5), np.int32)  # a length nothing else in this file decodes
        first = api.decode(tok, tokens)
        n_new = len(compiles)
        again = api.decode(tok, tokens + 1)
        n_seen = len(compiles) - n_new
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert first.shape == again.shape == (13 * tok.frames_per_token, 15, 3)
    assert 1 <= n_new <= 2 and n_seen == 0


def test_bad_inputs_are_named(trained):
    workdir, _, _ = trained
    tok = runner.load_tokenizer(workdir)
    with pytest.raises(MotionDataError, match="clip has 3 frames; the tokenizer needs at least 4"):
        api.encode(tok, _waving_walk(0)[:3])
    with pytest.raises(MotionDataError, match=r"expected \[B, T, 93\] features, got \[1, 8, 80\]"):
        api.encode_normalized_features(tok, np.zeros((1, 8, 80)))
    with pytest.raises(MotionDataError, match=r"expected \[T', 5\] tokens"):
        api.decode(tok, np.zeros((4, 3), np.int32))
    with pytest.raises(MotionDataError, match=r"token ids must be in \[0, 32\)"):
        api.decode(tok, np.full((4, 5), 99, np.int32))
    with pytest.raises(MotionDataError, match="tokens: expected at least one token step"):
        api.replace_part(tok, np.zeros((4, 5), np.int32), np.zeros((0, 5), np.int32), "left_arm")
    with pytest.raises(ValueError, match="unknown body part 'tail'"):
        api.mask_part(tok, np.zeros((4, 5), np.int32), "tail")


def test_window_must_hold_whole_tokens(dataset, tmp_path):
    with pytest.raises(ValueError, match="multiple of frames per token"):
        runner.train(tiny_config(window=30), dataset, str(tmp_path), progress=False)


def test_a_run_killed_with_sigkill_resumes_to_the_state_of_an_uninterrupted_run(dataset, tmp_path):
    """The real thing: `hvla tokenizer train` in a subprocess, SIGKILLed after its first
    checkpoint, then run again to the end; the final state equals an uninterrupted run's."""
    import os
    import signal
    import subprocess
    import sys
    import time

    sets = ["--set", "tokenizer_train.steps=40", "--set", "tokenizer_train.checkpoint_every=4",
            "--set", "tokenizer_train.eval_every=1000", "--set", "tokenizer_train.log_every=1000"]  # fmt: skip
    cfg = os.path.join(os.path.dirname(__file__), "..", "experiments", "tokenizer_ci_tiny.py")

    def cmd(workdir):
        return [sys.executable, "-m", "hvla_jax.cli", "tokenizer", "train", "--config", cfg,
                "--data", dataset, "--workdir", str(workdir), "--no-progress", *sets]  # fmt: skip

    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    killed = tmp_path / "killed"
    proc = subprocess.Popen(cmd(killed), env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)  # fmt: skip
    ckpts = killed / "checkpoints"
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        done = [p for p in ckpts.glob("*") if p.name.isdigit()] if ckpts.exists() else []
        if done:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    first = sorted(int(p.name) for p in ckpts.glob("*") if p.name.isdigit())
    assert first and first[-1] < 40
    subprocess.run(cmd(killed), env=env, check=True, capture_output=True)
    subprocess.run(cmd(tmp_path / "straight"), env=env, check=True, capture_output=True)
    # the whole training state: parameters, optimiser moments, codebook statistics, rng
    from hvla_jax.checkpoint import load_config_json

    cfg = C.from_dict(C.Config, load_config_json(str(killed)))
    a, _ = runner.train(cfg, dataset, str(killed), progress=False, tensorboard=False)
    b, _ = runner.train(cfg, dataset, str(tmp_path / "straight"), progress=False,
                        tensorboard=False)  # fmt: skip
    assert int(a.step) == int(b.step) == 40
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_eval_refuses_clips_the_tokenizer_trained_on_and_split_key_trains_on_another_split(
    tmp_path, capsys
):
    from hvla_jax.cli import main

    path = tmp_path / "ds"
    # clip i: split_random train unless i % 4 == 0; split_param test for i % 3 == 0
    clips = [
        make_clip(_waving_walk(i), 20.0, meta={
            "split_random": "test" if i % 4 == 0 else "train",
            "split_param": "test" if i % 3 == 0 else "train"})
        for i in range(12)
    ]  # fmt: skip
    write_dataset(clips, path, source="test", fps=20.0, progress=False)
    cfg = tiny_config(steps=2, eval_every=1000, log_every=1000, checkpoint_every=1000)
    runner.train(cfg, str(path), str(tmp_path / "rand"), progress=False, tensorboard=False)

    def evaluate(workdir, key):
        return main(["tokenizer", "eval", "--workdir", str(workdir), "--data", str(path),
                     "--split", "test", "--split-key", key])  # fmt: skip

    assert evaluate(tmp_path / "rand", "split_random") == 0
    # split_param's test clips 3, 6 and 9 are split_random train clips: refused
    assert evaluate(tmp_path / "rand", "split_param") != 0
    assert "3 of the 4 clips of split_param=test are clips the tokenizer trained on" in (
        capsys.readouterr().err
    )
    param = dataclasses.replace(cfg, tokenizer_train=dataclasses.replace(
        cfg.tokenizer_train, split_key="split_param"))  # fmt: skip
    runner.train(param, str(path), str(tmp_path / "param"), progress=False, tensorboard=False)
    assert evaluate(tmp_path / "param", "split_param") == 0
    assert evaluate(tmp_path / "param", "split_random") != 0  # now split_random's test overlaps


def _untrained_parts_tokenizer():
    """Enough of a tokenizer for the input checks, which run before any network."""
    return api.MotionTokenizer(
        params={}, codebook=jnp.zeros((5, 32, 2)), mean=jnp.zeros(93), std=jnp.ones(93), cfg=TINY
    )


def test_non_finite_joints_are_refused_not_encoded_as_code_zero():
    tok = _untrained_parts_tokenizer()
    joints = _waving_walk(0)
    joints[10, S.LEFT_HAND, 1] = np.nan
    with pytest.raises(MotionDataError, match="non-finite") as e:
        api.encode(tok, joints, path="walk.npz")
    assert e.value.path == "walk.npz" and e.value.field == "joints"
    with pytest.raises(MotionDataError, match="non-finite"):
        api.encode_many(tok, [_waving_walk(1), joints])
    with pytest.raises(MotionDataError, match="non-finite"):
        api.encode_normalized_features(tok, np.full((1, 8, 93), np.inf, np.float32))


@pytest.mark.parametrize("part", [-1, 5])
def test_out_of_range_part_index_is_refused(part):
    tok = _untrained_parts_tokenizer()
    tokens = np.zeros((4, 5), np.int32)
    with pytest.raises(ValueError, match="part index .* out of range"):
        api.mask_part(tok, tokens, part)
    with pytest.raises(ValueError, match="part index .* out of range"):
        api.replace_part(tok, tokens, tokens + 1, part)
    assert (api.mask_part(tok, tokens, 4)[:, 4] == api.MASK).all()  # in range still works


@pytest.mark.parametrize("num_frames", [0, 17])
def test_decode_refuses_num_frames_the_tokens_do_not_cover(num_frames):
    tok = _untrained_parts_tokenizer()
    with pytest.raises(MotionDataError, match="num_frames .* decode to 16 frames"):
        api.decode(tok, np.zeros((4, 5), np.int32), num_frames=num_frames)


def test_joints_at_another_rate_are_resampled_to_the_tokenizer_s(trained):
    """encode(..., fps=) and Clip objects (their own fps) are resampled to tok.fps first:
    the velocity features assume it, so 40 fps joints taken as 20 fps would encode motion
    twice as fast. The same motion at 40 fps then gives the 20 fps clip's tokens."""
    from hvla_jax.clip import make_clip, resample

    tok = runner.load_tokenizer(trained[0])
    at20 = _waving_walk(2)[:81]
    # the same motion sampled twice as densely (exact at the 20 fps frames)
    at40 = np.asarray(resample(at20, 20.0, 40.0), np.float32)
    want = api.encode(tok, at20)
    np.testing.assert_array_equal(api.encode(tok, at40, fps=40.0), want)
    np.testing.assert_array_equal(api.encode(tok, make_clip(at40, 40.0)), want)
    many = api.encode_many(tok, [make_clip(at40, 40.0), at20])  # bucket padding as at20's
    np.testing.assert_array_equal(many[0], many[1])
    assert api.encode(tok, at40).shape[0] == 2 * want.shape[0]  # read as 20 fps: twice as long
    np.testing.assert_array_equal(api.reconstruct(tok, make_clip(at40, 40.0)),
                                  api.reconstruct(tok, at20))  # fmt: skip
    with pytest.raises(MotionDataError, match="fps 30 given for a clip at 40 fps"):
        api.encode(tok, make_clip(at40, 40.0), fps=30.0)
    with pytest.raises(MotionDataError, match="absurd frame rate"):
        api.encode(tok, at40, fps=0.0)


def test_encode_many_in_fixed_batches_gives_each_clip_its_own_tokens(trained):
    """Buckets go through in padded batches of fixed shapes: the tokens do not depend on the
    batch size or on the other clips, and a call with another row count compiles nothing new
    (each bucket at its own row count recompiled nearly every chunk of `hvla lm data`)."""
    tok = runner.load_tokenizer(trained[0])
    clips = [_waving_walk(k)[: 40 + 9 * k] for k in range(7)]  # 40-76 frames: 2 buckets
    one = api.encode_many(tok, clips, batch=1)
    for batch in (2, 3, 64):
        for got, want in zip(api.encode_many(tok, clips, batch=batch), one, strict=True):
            np.testing.assert_array_equal(got, want)
    same_bucket = [_waving_walk(k)[: 40 + 4 * k] for k in range(4)]  # 40-52 frames: one bucket
    api.encode_features.clear_cache()
    api.encode_many(tok, same_bucket[:3])  # 3 rows, padded to 4
    before = api.encode_features._cache_size()
    api.encode_many(tok, same_bucket)  # 4 rows: the same program
    assert api.encode_features._cache_size() == before == 1
    with pytest.raises(ValueError, match="batch: expected a row count >= 1"):
        api.encode_many(tok, clips, batch=0)


def test_heading_loss_is_the_recovered_heading_error_and_has_finite_gradients():
    from hvla_jax import features as F

    rng = np.random.default_rng(1)
    x = jnp.asarray(rng.normal(size=(2, 16, 93)), jnp.float32)
    mean = jnp.asarray(rng.normal(size=93), jnp.float32)
    std = jnp.asarray(rng.uniform(0.5, 2.0, size=93), jnp.float32)
    pred = x.at[..., F.FEATURE_NAMES.index("root.yaw_rate")].add(0.1)  # a constant bias
    # the heading recover_root integrates from each, differenced: the loss is its mean |.|
    h_pred = F.recover_root(pred * std + mean, 20.0)[0]
    h_true = F.recover_root(x * std + mean, 20.0)[0]
    want = float(jnp.mean(jnp.abs(h_pred - h_true)))
    assert want > 0.01  # the bias grows with the frame index
    assert float(T.heading_error(pred, x, std, mean, 20.0)) == pytest.approx(want, rel=1e-4)
    assert float(T.heading_error(x, x, std, mean, 20.0)) < 1e-5
    # a bias in another channel is not a heading error
    other = x.at[..., F.FEATURE_NAMES.index("root.vel_x")].add(0.1)
    assert float(T.heading_error(other, x, std, mean, 20.0)) < 1e-5
    g = jax.grad(lambda p: T.heading_error(p, x, std, mean, 20.0))(x)  # exact: 0/0 without the eps
    assert np.isfinite(np.asarray(g)).all()
    # in the objective: the weight adds weight * heading error to the loss
    st = T.init_state(TINY, TINY_TRAIN, x, jax.random.PRNGKey(0))
    base, aux = T.loss_fn(st.params, st.vq, x, TINY, mean, std, 20.0)
    heavy = dataclasses.replace(TINY, heading_weight=2.0)
    loss, aux2 = T.loss_fn(st.params, st.vq, x, heavy, mean, std, 20.0)
    head = float(aux["losses"]["heading"])
    assert head > 0 and float(loss) == pytest.approx(float(base) + 2.0 * head, rel=1e-5)


def test_root_drift_loss_is_recover_roots_drift_with_the_true_heading():
    from hvla_jax import features as F

    rng = np.random.default_rng(2)
    x = jnp.asarray(rng.normal(size=(2, 16, 93)), jnp.float32)  # a clip that turns
    mean = jnp.asarray(rng.normal(size=93), jnp.float32)
    std = jnp.asarray(rng.uniform(0.5, 2.0, size=93), jnp.float32)
    vx, vy = F.FEATURE_NAMES.index("root.vel_x"), F.FEATURE_NAMES.index("root.vel_y")
    pred = x.at[..., vx].add(0.1).at[..., vy].add(-0.05)  # the yaw rate stays true
    # the drift recover_root integrates (world frame), the loss is its mean distance
    r_pred = F.recover_root(pred * std + mean, 20.0)[1][..., :2]
    r_true = F.recover_root(x * std + mean, 20.0)[1][..., :2]
    want = float(jnp.mean(jnp.linalg.norm(r_pred - r_true, axis=-1)))
    assert want > 0.01
    got = float(T.root_velocity_drift(pred, x, std, mean, 20.0))
    assert got == pytest.approx(want, rel=1e-3)
    yaw = x.at[..., F.FEATURE_NAMES.index("root.yaw_rate")].add(0.1)
    assert float(T.root_velocity_drift(yaw, x, std, mean, 20.0)) < 1e-5
    g = jax.grad(lambda p: T.root_velocity_drift(p, x, std, mean, 20.0))(x)
    assert np.isfinite(np.asarray(g)).all()


def test_root_relative_loss_ignores_where_the_root_is_and_sees_the_pose():
    rng = np.random.default_rng(3)
    target = jnp.asarray(rng.normal(size=(2, 16, 15, 3)), jnp.float32)
    moved = target + jnp.asarray(rng.normal(size=(2, 16, 1, 3)), jnp.float32)  # root moved
    assert float(T.root_relative_error(moved, target)) < 1e-5
    assert float(T.position_error(moved, target)) > 0.5  # the global term sees it
    bent = target.at[..., S.JOINT_INDEX["left_wrist"], 2].add(0.15)  # one joint 15 cm off
    assert float(T.root_relative_error(bent, target)) == pytest.approx(0.01, rel=1e-3)
    lifted = target.at[..., S.ROOT, 2].add(0.15)  # a lifted pelvis moves the other 14
    assert float(T.root_relative_error(lifted, target)) == pytest.approx(0.14, rel=1e-3)


def test_part_weights_weigh_the_reconstruction_term_part_by_part():
    from hvla_jax import features as F

    w = T.part_channel_weights(dataclasses.replace(TINY, part_weights=(1.0, 1.0, 3.0, 1.0, 0.5)))
    assert (w[F.PART_SLICES[2]] == 3.0).all() and (w[F.PART_SLICES[4]] == 0.5).all()
    assert (w[F.PART_SLICES[0]] == 1.0).all() and w.shape == (F.FEATURE_DIM,)
    rng = np.random.default_rng(4)
    x = jnp.asarray(rng.normal(size=(2, 16, 93)), jnp.float32)
    mean = jnp.zeros(93, jnp.float32)
    std = jnp.ones(93, jnp.float32)
    st = T.init_state(TINY, TINY_TRAIN, x, jax.random.PRNGKey(0))

    def losses(cfg):
        return T.loss_fn(st.params, st.vq, x, cfg, mean, std, 20.0)[1]["losses"]

    plain = losses(TINY)
    ones = losses(dataclasses.replace(TINY, part_weights=(1.0,) * 5))
    assert float(ones["reconstruction"]) == float(plain["reconstruction"])  # bit for bit
    # doubling every part doubles the term; weighing the torso alone moves it by the torso's
    twice = losses(dataclasses.replace(TINY, part_weights=(2.0,) * 5))
    assert float(twice["reconstruction"]) == pytest.approx(2 * float(plain["reconstruction"]))
    torso = losses(dataclasses.replace(TINY, part_weights=(1.0, 1.0, 3.0, 1.0, 1.0)))
    assert float(torso["reconstruction"]) > float(plain["reconstruction"])
    heavy = dataclasses.replace(TINY, root_relative_weight=2.0)
    loss = T.loss_fn(st.params, st.vq, x, heavy, mean, std, 20.0)[0]
    base = T.loss_fn(st.params, st.vq, x, TINY, mean, std, 20.0)[0]
    rel = float(plain["root_relative"])
    assert rel > 0 and float(loss) == pytest.approx(float(base) + 2.0 * rel, rel=1e-5)


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("part_weights", (1.0, 2.0), "5 weights"),
        ("part_weights", (1.0, 1.0, 0.0, 1.0, 1.0), "finite weights > 0"),
        ("root_relative_weight", -1.0, "root_relative_weight"),
    ],
)
def test_bad_loss_weights_are_refused(field, value, match):
    with pytest.raises(ValueError, match=match):
        dataclasses.replace(TINY, **{field: value}).validate()
    with pytest.raises(ValueError, match="part_weights"):
        dataclasses.replace(TINY, layout="whole_body", part_weights=(1.0,) * 5).validate()


def test_evaluate_edit_puts_true_channels_back(trained):
    # experiments/tokenizer_drift_sources.py: putting every true channel back leaves no error,
    # putting none back is the eval itself, and the root channels alone leave the local error
    from experiments.tokenizer_drift_sources import put_back, sources
    from hvla_jax import features as F
    from hvla_jax.tokenizer.evaluate import evaluate

    workdir, _, _ = trained
    tok = runner.load_tokenizer(workdir)
    clips = [_waving_walk(1)[:45], _waving_walk(2)]
    plain = evaluate(tok, clips)
    assert evaluate(tok, clips, edit=put_back(F.FEATURE_NAMES))["mpjpe_mm"] < 0.05
    rows = sources(tok, clips)
    assert rows["none"]["mpjpe_mm"] == pytest.approx(plain["mpjpe_mm"], rel=1e-6)
    assert rows["planar velocity"]["mpjpe_root_mm"] == pytest.approx(
        plain["mpjpe_root_mm"], rel=1e-4
    )  # a translation does not move joints relative to the root
    assert rows["yaw rate + planar velocity"]["mpjpe_mm"] < plain["mpjpe_mm"]
