"""The vision adapter: starts as the language model, freezes it, and learns to use the image."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from hvla_jax.config import LMConfig, VisionConfig, VisionTrainConfig
from hvla_jax.lm import decode
from hvla_jax.lm import model as lm_model
from hvla_jax.vision import model as vm
from hvla_jax.vision import training as vt

CFG = LMConfig(vocab_size=64, d_model=32, n_layers=4, n_heads=4, n_kv_heads=2, d_ff=64, max_len=64)
VC = VisionConfig(
    image_size=16, patch_size=8, d_model=32, n_layers=1, n_heads=2, d_ff=64, cross_every=2,
    cross_heads=4,
)  # fmt: skip


def _params(seed=0):
    return {
        "lm": lm_model.init_params(CFG, jax.random.PRNGKey(seed)),
        "vision": vm.init_vision_params(CFG, VC, jax.random.PRNGKey(seed + 1)),
    }


def _images(n, seed=0):
    return jax.random.randint(jax.random.PRNGKey(seed), (n, 16, 16, 3), 0, 256).astype(jnp.uint8)


def test_starts_as_the_language_model():
    params = _params()
    tok = jax.random.randint(jax.random.PRNGKey(2), (2, 12), 0, CFG.vocab_size)
    img = _images(2)
    np.testing.assert_array_equal(
        np.asarray(vm.forward(params, CFG, VC, tok, img)),
        np.asarray(lm_model.forward(params["lm"], CFG, tok)),
    )
    # the cached decoding path too (prefill + steps through apply_fn)
    lengths = jnp.array([12, 7])
    a = decode.generate(params["lm"], CFG, tok, lengths, jax.random.PRNGKey(0), max_new_tokens=6)
    b = decode.generate(
        params, CFG, tok, lengths, jax.random.PRNGKey(0), max_new_tokens=6,
        apply_fn=vm.make_apply_fn(VC), context=vm.encode_images(params, VC, img),
    )  # fmt: skip
    np.testing.assert_array_equal(np.asarray(a.tokens), np.asarray(b.tokens))


def test_precomputed_keys_values_decode_like_visual_tokens():
    params = _params()
    params["vision"] = jax.tree_util.tree_map_with_path(  # open gates: the image matters
        lambda p, x: jnp.full_like(x, 0.7) if "gate" in str(p[-1]) else x, params["vision"]
    )
    tok = jax.random.randint(jax.random.PRNGKey(4), (2, 10), 0, CFG.vocab_size)
    visual = vm.encode_images(params, VC, _images(2, seed=5))
    kv = vm.cross_keys_values(params, CFG, visual)
    assert kv["k"].shape == (CFG.n_layers // VC.cross_every, 2, VC.num_patches, 4, 8)
    la, _ = vm.apply(params, CFG, VC, tok, visual)
    lb, _ = vm.apply(params, CFG, VC, tok, kv)
    np.testing.assert_allclose(np.asarray(la), np.asarray(lb), atol=1e-5)
    lengths = jnp.array([10, 6])
    outs = [
        decode.generate(
            params,
            CFG,
            tok,
            lengths,
            jax.random.PRNGKey(0),
            max_new_tokens=6,
            apply_fn=vm.make_apply_fn(VC),
            context=c,
        )  # fmt: skip
        for c in (visual, kv)
    ]
    np.testing.assert_array_equal(np.asarray(outs[0].tokens), np.asarray(outs[1].tokens))


def test_cached_decoding_scores_like_the_full_forward_with_open_gates():
    """Generation's path (prefill a prompt, then one token a step through the cache) gives the
    adapter's full-sequence logits at every answer position when the gates are open, so what
    the adapter is trained on (teacher-forced logits) is what it samples from."""
    params = _params(seed=3)
    params["vision"] = jax.tree_util.tree_map_with_path(
        lambda p, x: jnp.full_like(x, 0.8) if "gate" in str(p[-1]) else x, params["vision"]
    )
    seq = jax.random.randint(jax.random.PRNGKey(7), (2, 14), 0, CFG.vocab_size)
    visual = vm.encode_images(params, VC, _images(2, seed=9))
    full, _ = vm.apply(params, CFG, VC, seq, visual)
    closed = vm.apply(_params(seed=3), CFG, VC, seq, visual)[0]
    assert float(jnp.abs(full - closed).max()) > 1e-2  # the open gates change the logits
    fn = vm.make_apply_fn(VC)
    first = 5  # prompt length
    cache = decode.init_cache(CFG, 2, 32)
    last, cache = decode.prefill(
        params, CFG, seq[:, :first], jnp.array([first, first]), cache, fn, visual
    )
    steps = [last]
    for i in range(first, seq.shape[1] - 1):
        logits, cache = decode.decode_step(params, CFG, seq[:, i], cache, fn, visual)
        steps.append(logits)
    np.testing.assert_allclose(
        np.asarray(jnp.stack(steps, 1)), np.asarray(full[:, first - 1 : -1]), atol=2e-5
    )


def test_cross_attention_alone_has_no_text_only_path():
    """vision.cross_mlp=False: no feed-forward after the cross-attention, so with the values
    it reads zeroed the adapter is the language model however open its gates; with the
    feed-forward (the default) an open gate changes the text's logits on its own."""
    seq = jax.random.randint(jax.random.PRNGKey(8), (2, 12), 0, CFG.vocab_size)
    img = _images(2, seed=4)
    lm_logits = np.asarray(lm_model.forward(_params()["lm"], CFG, seq))
    for cross_mlp in (False, True):
        vc = dataclasses.replace(VC, cross_mlp=cross_mlp)
        params = {
            "lm": _params()["lm"],
            "vision": vm.init_vision_params(CFG, vc, jax.random.PRNGKey(1)),
        }
        names = {
            str(getattr(k, "key", k))
            for path, _ in jax.tree_util.tree_leaves_with_path(params["vision"]["xattn"])
            for k in path
        }
        assert ({"mlp_gate", "up", "down"} <= names) == cross_mlp

        def edit(path, x):
            name = [str(getattr(k, "key", k)) for k in path]
            if name[-1] in ("attn_gate", "mlp_gate"):
                return jnp.full_like(x, 0.8)
            return jnp.zeros_like(x) if {"v", "o"} & set(name) else x  # values and output: 0

        params["vision"] = jax.tree_util.tree_map_with_path(edit, params["vision"])
        got = np.asarray(vm.forward(params, CFG, vc, seq, img))
        if cross_mlp:
            assert np.abs(got - lm_logits).max() > 1e-2
        else:
            np.testing.assert_allclose(got, lm_logits, atol=1e-5)


def test_open_gates_make_the_image_matter():
    params = _params()
    params["vision"] = jax.tree_util.tree_map_with_path(
        lambda p, x: jnp.full_like(x, 0.5) if "gate" in str(p[-1]) else x, params["vision"]
    )
    tok = jnp.zeros((2, 8), jnp.int32)
    out = np.asarray(vm.forward(params, CFG, VC, tok, _images(2)))
    assert np.abs(out[0] - out[1]).max() > 1e-4  # same tokens, different images


def _batch(colour_bits):
    """Same prompt in every row; the answer token (at the last position) is 10 + the colour
    of the row's image, so only the image tells which."""
    n = len(colour_bits)
    imgs = np.zeros((n, 16, 16, 3), np.uint8)
    imgs[np.arange(n), :, :, 0] = np.where(colour_bits, 255, 0)[:, None, None]
    imgs[np.arange(n), :, :, 2] = np.where(colour_bits, 0, 255)[:, None, None]
    tokens = np.tile(np.arange(1, 9, dtype=np.int32), (n, 1))
    targets = np.zeros_like(tokens)
    targets[:, -1] = 10 + np.asarray(colour_bits)
    mask = np.zeros_like(tokens)
    mask[:, -1] = 1
    return {
        "tokens": jnp.asarray(tokens), "targets": jnp.asarray(targets),
        "loss_mask": jnp.asarray(mask), "segment_ids": jnp.ones_like(jnp.asarray(tokens)),
        "positions": jnp.broadcast_to(jnp.arange(8, dtype=jnp.int32), tokens.shape),
        "images": jnp.asarray(imgs),
    }  # fmt: skip


def test_frozen_layers_stay_bit_identical_and_the_adapter_learns_the_image():
    params = _params()
    lm_before = jax.tree.map(np.array, params["lm"])
    vision_before = jax.tree.map(np.array, params["vision"])
    tcfg = VisionTrainConfig(steps=60, learning_rate=1e-2, warmup_ratio=0.05, weight_decay=0.0)
    tx = vt.make_optimizer(tcfg)
    state = vt.init_state(params, tx, 0)
    # no optimiser state is kept for the frozen subtree
    extra = vm.count_params(state.opt_state) - 2 * vm.count_params(params["vision"])
    assert 0 <= extra <= 4  # Adam's two moments of the adapter, and step counters
    step = vt.make_train_step(CFG, VC, tx)
    batch = _batch([0, 1] * 4)
    first = None
    for _ in range(tcfg.steps):
        state, m = step(state, batch)
        first = float(m["loss"]) if first is None else first
    # (a random frozen model with tied 0.02-scale embeddings cannot make confident logits:
    # the floor here is ~3.48 nats from 4.10)
    assert float(m["loss"]) < first - 0.5
    assert float(m["answer_accuracy"]) == 1.0  # above the 0.5 that the text alone allows
    for a, b in zip(jax.tree.leaves(lm_before), jax.tree.leaves(state.params["lm"]), strict=True):
        np.testing.assert_array_equal(a, np.asarray(b))
    changed = [
        not np.array_equal(a, np.asarray(b))
        for a, b in zip(
            jax.tree.leaves(vision_before), jax.tree.leaves(state.params["vision"]), strict=True
        )
    ]
    assert all(changed)
    # held-out rows: the colour still decides the answer
    test = _batch([1, 0, 1, 0])
    pred = np.argmax(
        np.asarray(vm.forward(state.params, CFG, VC, test["tokens"], test["images"]))[:, -1], -1
    )
    np.testing.assert_array_equal(pred, [11, 10, 11, 10])
    # the image ablation of evaluation: another row's image (the other colour here) costs the
    # trained adapter its answers; the untrained one (tanh gates at 0) ignores images exactly
    from hvla_jax.vision import runner as vr

    rows = {k: np.asarray(v) for k, v in test.items()}
    trained = vr.evaluate(state.params, CFG, VC, rows, 4)
    assert trained["answer_accuracy"] == 1.0 and trained["image_gain"] > 0.25
    untrained = vr.evaluate(_params(), CFG, VC, rows, 4)
    assert untrained["image_gain"] == 0.0


def test_bad_configs_and_images_are_named():
    with pytest.raises(ValueError, match="cross_every"):
        vm.init_vision_params(
            CFG, VisionConfig(cross_every=3, image_size=16), jax.random.PRNGKey(0)
        )
    with pytest.raises(ValueError, match="patch_size"):
        VisionConfig(image_size=20, patch_size=8).validate()
    params = _params()
    with pytest.raises(ValueError, match="vision.image_size"):
        vm.encode_images(params, VC, jnp.zeros((1, 32, 32, 3), jnp.uint8))


@pytest.mark.parametrize("pool", ["mean", "attention"])
def test_position_head_learns_where_the_object_is(pool):
    """vision.position_head: a head on the patch tokens (their mean, or a soft arg-max over
    them), trained beside the answers to predict the target's direction and distance; the
    tree without it is unchanged."""
    vc = dataclasses.replace(VC, position_head=True, position_pool=pool)
    assert "position" not in _params()["vision"]
    params = {"lm": lm_model.init_params(CFG, jax.random.PRNGKey(0)),
              "vision": vm.init_vision_params(CFG, vc, jax.random.PRNGKey(1))}  # fmt: skip
    if pool == "mean":
        assert params["vision"]["position"]["dense"]["kernel"].shape == (vc.d_model, 3)
    else:
        assert params["vision"]["position"]["soft_argmax"]["place"].shape == (vc.num_patches, 3)
    with pytest.raises(ValueError, match="vision.position_pool"):
        dataclasses.replace(vc, position_pool="max").validate()
    # a white 4-px square in one of 4 columns: the object's bearing, left to right
    cols = np.arange(8) % 4
    batch = {k: v for k, v in _batch([0, 1] * 4).items()}
    imgs = np.zeros((8, 16, 16, 3), np.uint8)
    for i, c in enumerate(cols):
        imgs[i, 6:10, 4 * c : 4 * c + 4] = 255
    batch["images"] = jnp.asarray(imgs)
    xy = np.stack([np.ones(8), (1.5 - cols) / 2.0], axis=1)  # left columns: y > 0
    target = vm.position_target(xy)
    np.testing.assert_allclose(np.linalg.norm(target[:, :2], axis=1), 1.0, rtol=1e-6)
    batch["target_position"] = jnp.asarray(target)
    tcfg = VisionTrainConfig(steps=80, learning_rate=1e-2, warmup_ratio=0.05, weight_decay=0.0)
    tx = vt.make_optimizer(tcfg)
    state = vt.init_state(params, tx, 0)
    step = vt.make_train_step(CFG, vc, tx)
    first = None
    for _ in range(tcfg.steps):
        state, m = step(state, batch)
        first = float(m["position_mse"]) if first is None else first
    assert float(m["position_mse"]) < 0.2 * first
    visual = vm.encode_images(state.params, vc, batch["images"])
    pred = np.asarray(vm.predict_position(state.params, vc, visual))
    assert pred.shape == (8, 3)
    outer = (cols == 0) | (cols == 3)  # the far-left and far-right objects told apart
    assert (np.sign(pred[outer, 1]) == np.sign(target[outer, 1])).all()


def test_position_tokens_carry_the_predicted_position_to_the_cross_attention():
    """vision.position_tokens: tokens made from the position head's prediction are appended
    to the patch tokens, in training and in decoding; gates at 0 still give the language model."""
    with pytest.raises(ValueError, match="vision.position_tokens"):
        dataclasses.replace(VC, position_tokens=2).validate()
    vc = dataclasses.replace(VC, position_head=True, position_tokens=2)
    params = {"lm": lm_model.init_params(CFG, jax.random.PRNGKey(0)),
              "vision": vm.init_vision_params(CFG, vc, jax.random.PRNGKey(1))}  # fmt: skip
    img = _images(2, seed=3)
    visual, pred = vm.encode(params, vc, img)
    assert vc.num_visual_tokens == vc.num_patches + 2
    assert visual.shape == (2, vc.num_visual_tokens, vc.d_model) and pred.shape == (2, 3)
    # the appended tokens are a function of the prediction alone
    where = vm.PositionTokens(vc).apply({"params": params["vision"]["where"]}, pred)
    np.testing.assert_array_equal(np.asarray(visual[:, -2:]), np.asarray(where))
    shifted = vm.PositionTokens(vc).apply({"params": params["vision"]["where"]}, pred + 0.5)
    assert float(jnp.abs(shifted - where).mean()) > 0.1  # LayerNormed: not a small shift
    tok = jax.random.randint(jax.random.PRNGKey(2), (2, 12), 0, CFG.vocab_size)
    np.testing.assert_array_equal(
        np.asarray(vm.forward(params, CFG, vc, tok, img)),
        np.asarray(lm_model.forward(params["lm"], CFG, tok)),
    )
    params["vision"] = jax.tree_util.tree_map_with_path(  # open gates: the tokens matter
        lambda p, x: jnp.full_like(x, 0.7) if "gate" in str(p[-1]) else x, params["vision"]
    )
    kv = vm.cross_keys_values(params, CFG, visual)
    assert kv["k"].shape[2] == vc.num_visual_tokens
    la, _ = vm.apply(params, CFG, vc, tok, visual)
    lb, _ = vm.apply(params, CFG, vc, tok, kv)
    np.testing.assert_allclose(np.asarray(la), np.asarray(lb), atol=1e-5)
    # the answer loss reaches the position tokens' MLP and, through the prediction, the head
    batch = dict(_batch([0, 1]), images=img, target_position=jnp.zeros((2, 3)))
    # jitted: op by op, this gradient took 36 s on a 2-core CPU
    grads = jax.jit(jax.grad(lambda p: vt.loss_fn(p, CFG, vc, batch)[0]))(params)
    assert float(optax.global_norm(grads["vision"]["where"])) > 0
    assert float(optax.global_norm(grads["vision"]["position"])) > 0


def test_teacher_forced_position_tokens():
    """vision_train.position_teacher_p: marked rows read position tokens made from the recorded
    position, the others from the prediction; the marks are a function of (seed, step)."""
    from hvla_jax.vision import runner as vr

    vc = dataclasses.replace(VC, position_head=True, position_tokens=1)
    params = {"lm": lm_model.init_params(CFG, jax.random.PRNGKey(0)),
              "vision": vm.init_vision_params(CFG, vc, jax.random.PRNGKey(1))}  # fmt: skip
    img = _images(4, seed=3)
    _, pred = vm.encode(params, vc, img)
    given = jnp.asarray(np.random.default_rng(0).normal(size=(4, 3)), jnp.float32)
    use = jnp.array([True, False, True, False])
    visual, _ = vm.encode(params, vc, img, (given, use))
    expect = vm.PositionTokens(vc).apply({"params": params["vision"]["where"]},
                                         jnp.where(use[:, None], given, pred))  # fmt: skip
    np.testing.assert_allclose(np.asarray(visual[:, -1:]), np.asarray(expect), atol=1e-6)
    only = dataclasses.replace(vc, patch_tokens=False)
    assert only.num_visual_tokens == 1
    np.testing.assert_allclose(np.asarray(vm.encode(params, only, img, (given, use))[0]),
                               np.asarray(expect), atol=1e-6)  # fmt: skip
    with pytest.raises(ValueError, match="vision.patch_tokens"):
        dataclasses.replace(VC, patch_tokens=False).validate()
    rows = {"tokens": np.arange(40).reshape(20, 2), "images": np.zeros((20, 2, 2, 3), np.uint8)}
    a = vr.make_batch(rows, 3, 64, 0, 0.0, teacher_p=0.5)
    b = vr.make_batch(rows, 3, 64, 0, 0.0, teacher_p=0.5)
    np.testing.assert_array_equal(a["position_teacher"], b["position_teacher"])
    assert 0.2 < a["position_teacher"].mean() < 0.8
    assert "position_teacher" not in vr.make_batch(rows, 3, 64, 0, 0.0)
    vr.check_teacher(VisionTrainConfig(position_teacher_p=0.5), vc)
    for bad, v in [(0.5, VC), (1.5, vc), (-0.1, vc)]:
        with pytest.raises(ValueError, match="vision_train.position_teacher_p"):
            vr.check_teacher(VisionTrainConfig(position_teacher_p=bad), v)


def test_position_head_without_scene_records_is_refused():
    from hvla_jax.vision import runner as vr

    rows = {"tokens": np.zeros((2, 8), np.int32)}
    vr.check_position_targets(VC, rows, "data/vision/train")  # no head: nothing needed
    with pytest.raises(ValueError, match=r"data/vision/train: vision.position_head"):
        vr.check_position_targets(dataclasses.replace(VC, position_head=True), rows,
                                  "data/vision/train")  # fmt: skip
    rows["target_position"] = np.zeros((2, 3), np.float32)
    with pytest.raises(ValueError, match=r"x: vision.position_head"):  # the per-kind targets
        vr.check_position_targets(dataclasses.replace(VC, position_head=True), rows, "x")
    rows["object_positions"] = np.zeros((2, 6, 3), np.float32)
    rows["object_present"] = np.zeros((2, 6), np.float32)
    vr.check_position_targets(dataclasses.replace(VC, position_head=True), rows, "x")


def _two_kind_images(n, seed=0):
    """16-px images holding a red square (kind 0, always) in one of 4 columns and, in half of
    them, a green square (kind 3) in another; with the per-kind targets."""
    rng = np.random.default_rng(seed)
    imgs = np.zeros((n, 16, 16, 3), np.uint8)
    objects = []
    for i in range(n):
        cols = rng.permutation(4)[:2]
        imgs[i, 2:6, 4 * cols[0] : 4 * cols[0] + 4, 0] = 255
        objs = {0: (1.0, (1.5 - cols[0]) / 2.0)}  # left columns: y > 0
        if i % 2:
            imgs[i, 10:14, 4 * cols[1] : 4 * cols[1] + 4, 1] = 255
            objs[3] = (1.0, (1.5 - cols[1]) / 2.0)
        objects.append(objs)
    pos, present = vm.object_targets(objects)
    return imgs, pos, present


def test_object_position_head_sees_each_kind():
    """vision.position_objects: the head predicts every object kind's presence and position;
    one position token per kind; teacher forcing and the position-pretraining step (encoder
    and head alone, the cross-attention and the language model untouched) on those targets."""
    from hvla_jax.vision import runner as vr

    with pytest.raises(ValueError, match="vision.position_objects"):
        dataclasses.replace(VC, position_objects=True).validate()
    vc = dataclasses.replace(
        VC,
        position_head=True,
        position_objects=True,
        position_tokens=1,
        position_pool="attention",
        patch_tokens=False,
        gate_init=0.5,
    )
    assert vc.num_visual_tokens == vc.num_position_tokens == 6
    params = {"lm": lm_model.init_params(CFG, jax.random.PRNGKey(0)),
              "vision": vm.init_vision_params(CFG, vc, jax.random.PRNGKey(1))}  # fmt: skip
    imgs, pos, present = _two_kind_images(32)
    np.testing.assert_array_equal(present.sum(0), [32, 0, 0, 16, 0, 0])
    np.testing.assert_allclose(pos[0, 0, :2], vm.position_target(
        [[1.0, (1.5 - np.argmax(imgs[0, 3, ::4, 0])) / 2.0]])[0, :2])  # fmt: skip
    visual, pred = vm.encode(params, vc, jnp.asarray(imgs))
    assert pred.shape == (32, 6, 4) and visual.shape == (32, 6, vc.d_model)
    # the recorded positions as the prediction: presence logits of +-8
    true = np.asarray(vm.teacher_prediction(vc, (pos, present)))
    np.testing.assert_array_equal(true[..., 3], np.where(present > 0, 8.0, -8.0))
    forced, _ = vm.encode(params, vc, jnp.asarray(imgs), ((pos, present), jnp.ones(32, bool)))
    expect = vm.PositionTokens(vc).apply({"params": params["vision"]["where"]}, true)
    np.testing.assert_allclose(np.asarray(forced), np.asarray(expect), atol=1e-6)
    # kinds are told apart even at the same position and presence
    assert float(jnp.abs(expect[:, 1] - expect[:, 2]).mean()) > 0.1

    rows = {"images": imgs, "object_positions": pos, "object_present": present,
            "target_position": pos[:, 0].copy()}  # fmt: skip
    tcfg = VisionTrainConfig(steps=400, learning_rate=3e-3, warmup_ratio=0.05,
                             weight_decay=0.0)  # fmt: skip
    tx = vt.make_optimizer(tcfg)
    state = vt.init_state(params, tx, 0)
    step = vt.make_position_step(vc, tx)
    before = jax.device_get(state.params)
    first = None
    for s in range(150):
        b = vr.make_position_batch(rows, s, 16, 0)
        state, m = step(state, {k: jnp.asarray(v) for k, v in b.items()})
        first = float(m["position_mse"]) if first is None else first
    assert float(m["position_mse"]) < 0.3 * first
    after = jax.device_get(state.params)
    for tree in ("xattn", "where"):  # no gradient, no decay: bit-identical
        jax.tree.map(np.testing.assert_array_equal, before["vision"][tree], after["vision"][tree])
    jax.tree.map(np.testing.assert_array_equal, before["lm"], after["lm"])
    pred = np.asarray(vr.predict_positions(state.params, vc, imgs, batch_size=8))
    assert ((pred[:, 3, 3] > 0) == (present[:, 3] > 0)).mean() > 0.9  # the green one, or not
    met = vm.position_metrics(vc, pred, rows)
    assert met["presence_accuracy"] > 0.9 and met["bearing_correlation"] > 0.8


def test_absent_kinds_tokens_do_not_depend_on_their_predicted_position():
    """With position_objects, an absent kind's position is zeros when recorded (teacher
    forcing) and arbitrary when predicted; its tokens must not tell the two apart, or the
    cross-attention reads at generation tokens it never saw in training."""
    vc = dataclasses.replace(VC, position_head=True, position_objects=True, position_tokens=1)
    k = vm.NUM_OBJECT_KINDS
    pt = vm.PositionTokens(vc)
    pred = jax.random.normal(jax.random.PRNGKey(0), (2, k, 4))
    params = pt.init(jax.random.PRNGKey(1), pred)
    absent = pred.at[:, 0, 3].set(-30.0)  # kind 0 absent, at some predicted position
    moved = absent.at[:, 0, :3].set(jnp.array([0.7, -0.4, 2.0]))
    zeros = absent.at[:, 0, :3].set(0.0)  # as teacher forcing records it
    a, b, c = (np.asarray(pt.apply(params, x)) for x in (absent, moved, zeros))
    np.testing.assert_allclose(a[:, 0], b[:, 0], atol=1e-5)
    np.testing.assert_allclose(a[:, 0], c[:, 0], atol=1e-5)
    np.testing.assert_allclose(a[:, 1:], b[:, 1:], atol=1e-6)  # the other kinds unchanged
    present = pred.at[:, 0, 3].set(30.0)  # a present kind's tokens do follow its position
    there = np.asarray(pt.apply(params, present))
    gone = np.asarray(pt.apply(params, present.at[:, 0, :3].set(0.0)))
    assert np.abs(there[:, 0] - gone[:, 0]).max() > 1e-2


def test_position_pretraining_batches_mirror_images_and_targets():
    """vision_train.position_pretrain_steps: batches are a function of (seed, step); a mirrored
    row has its image columns reversed and y negated in every target; the count is checked."""
    from hvla_jax.vision import runner as vr

    imgs, pos, present = _two_kind_images(8)
    imgs[:, 0, 0, 2] = np.arange(1, 9)  # each image's index, in a corner a mirror moves
    rows = {
        "images": imgs,
        "object_positions": pos,
        "object_present": present,
        "target_position": pos[:, 0].copy(),
        "tokens": np.zeros((8, 4), np.int32),
    }
    a, b = vr.make_position_batch(rows, 5, 64, 0), vr.make_position_batch(rows, 5, 64, 0)
    jax.tree.map(np.testing.assert_array_equal, a, b)
    assert set(a) == {"images", "object_positions", "object_present", "target_position"}
    assert not np.shares_memory(a["target_position"], rows["target_position"])
    flipped = 0
    for i in range(64):
        img = a["images"][i]
        mirrored = img[0, 0, 2] == 0
        j = int(img[0, -1, 2] if mirrored else img[0, 0, 2]) - 1
        sign = np.array([1.0, -1.0, 1.0]) if mirrored else np.ones(3)
        np.testing.assert_array_equal(img, imgs[j][:, ::-1] if mirrored else imgs[j])
        np.testing.assert_array_equal(a["object_positions"][i], pos[j] * sign)
        np.testing.assert_array_equal(a["target_position"][i], pos[j, 0] * sign)
        np.testing.assert_array_equal(a["object_present"][i], present[j])
        flipped += int(mirrored)
    assert 16 < flipped < 48
    head = dataclasses.replace(VC, position_head=True)
    vr.check_teacher(VisionTrainConfig(steps=10, position_pretrain_steps=5), head)
    for bad, v in [(5, VC), (10, head), (-1, head)]:
        with pytest.raises(ValueError, match="vision_train.position_pretrain_steps"):
            vr.check_teacher(VisionTrainConfig(steps=10, position_pretrain_steps=bad), v)


def test_pretraining_gets_its_own_schedule():
    """With position_pretrain_steps P, the answer steps run the same warm-up + cosine as a
    run without pretraining of steps - P steps."""
    plain = vt.make_schedule(VisionTrainConfig(steps=100, learning_rate=1e-3))
    both = vt.make_schedule(
        VisionTrainConfig(steps=160, position_pretrain_steps=60, learning_rate=1e-3)
    )
    pre = vt.make_schedule(VisionTrainConfig(steps=60, learning_rate=1e-3))
    for s in range(0, 160, 7):
        want = pre(s) if s < 60 else plain(s - 60)
        np.testing.assert_allclose(float(both(s)), float(want), rtol=1e-6, atol=1e-12)
    # answer_learning_rate: the answer phase at its own peak, the pretraining as before.
    slow = vt.make_schedule(
        VisionTrainConfig(
            steps=160, position_pretrain_steps=60, learning_rate=1e-3, answer_learning_rate=2e-4
        )
    )
    slow_plain = vt.make_schedule(VisionTrainConfig(steps=100, learning_rate=2e-4))
    for s in range(0, 160, 7):
        want = pre(s) if s < 60 else slow_plain(s - 60)
        np.testing.assert_allclose(float(slow(s)), float(want), rtol=1e-6, atol=1e-12)
    assert max(float(slow(s)) for s in range(60, 160)) < 2.01e-4
    no_pre = vt.make_schedule(
        VisionTrainConfig(steps=100, learning_rate=1e-3, answer_learning_rate=2e-4)
    )
    np.testing.assert_allclose(float(no_pre(50)), float(slow_plain(50)), rtol=1e-6)
    with pytest.raises(ValueError, match="vision_train.answer_learning_rate"):
        vt.make_schedule(VisionTrainConfig(steps=10, answer_learning_rate=-1.0))


def _with_schedule_count(opt_state, count):
    """opt_state with the learning-rate schedule's step count set to ``count``."""
    return _set_count(opt_state, optax.ScaleByScheduleState, count)


def _set_count(opt_state, kind, count):
    def put(s):
        return s._replace(count=jnp.asarray(count, s.count.dtype)) if isinstance(s, kind) else s

    return jax.tree.map(put, opt_state, is_leaf=lambda s: isinstance(s, kind))


def test_answer_phase_adam_starts_fresh_after_pretraining():
    """vision_train.position_pretrain_steps P: the pretraining gives the cross-attention no
    gradient, so a shared AdamW would reach the first answer step with zero moments but a
    bias correction of P steps (updates several times too large). AdamW restarts at step P,
    the schedule's count going on: the answer steps update as a run without pretraining."""
    p, answers = 6, 5
    both = VisionTrainConfig(steps=p + answers, position_pretrain_steps=p, learning_rate=1e-2,
                             warmup_ratio=0.2)  # fmt: skip
    plain = VisionTrainConfig(steps=answers, learning_rate=1e-2, warmup_ratio=0.2)
    assert both.weight_decay > 0  # the default decay, as a run has it
    # the optimiser alone: pretraining gradients on the encoder only, then the same answer
    # gradients into a restarted AdamW and into a fresh one without pretraining
    toy = {"lm": {"w": jnp.ones(3)},
           "vision": {"xattn": {"k": {"kernel": jnp.ones(4)}},
                      "encoder": {"patch": {"kernel": jnp.ones(4)}}}}  # fmt: skip
    tx, tx0 = vt.make_optimizer(both), vt.make_optimizer(plain)
    opt, opt0 = tx.init(toy), tx0.init(toy)
    pre = jax.tree.map(jnp.zeros_like, toy)
    pre["vision"]["encoder"]["patch"]["kernel"] = jnp.full(4, 0.01)
    for _ in range(p):
        _, opt = tx.update(pre, opt, toy)
    opt = vt.restart_adam(opt, jnp.asarray(True))
    grads = jax.tree.map(lambda x: jnp.full_like(x, 0.01), toy)
    for _ in range(answers):
        u, opt = tx.update(grads, opt, toy)
        u0, opt0 = tx0.update(grads, opt0, toy)
        jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6), u, u0)
    kept = vt.restart_adam(opt, jnp.asarray(False))  # not at the boundary: unchanged
    jax.tree.map(np.testing.assert_array_equal, kept, opt)

    # the answer step restarts it at step P: after pretraining, bit for bit a fresh AdamW
    # at the schedule's step P, however many answer steps follow
    vc = dataclasses.replace(VC, position_head=True)
    params = {"lm": lm_model.init_params(CFG, jax.random.PRNGKey(0)),
              "vision": vm.init_vision_params(CFG, vc, jax.random.PRNGKey(1))}  # fmt: skip
    state = vt.init_state(params, tx, 0)
    imgs = _images(8, seed=2)
    xy = np.random.default_rng(0).normal(size=(8, 2)) + [2.0, 0.0]
    target = jnp.asarray(vm.position_target(xy))
    pretrain = vt.make_position_step(vc, tx)
    for _ in range(p):
        state, _ = pretrain(state, {"images": imgs, "target_position": target})
    assert int(vt.adam_count(state.opt_state)) == p
    copy = jax.tree.map(jnp.array, state.params)  # the state is donated
    ref = vt.init_state(copy, tx, 0)
    ref = ref.replace(opt_state=_with_schedule_count(ref.opt_state, p), step=jnp.int32(p))
    step = vt.make_train_step(CFG, vc, tx, answer_start=p)
    batch = dict(_batch([0, 1] * 4), images=imgs, target_position=target)
    for _ in range(answers):
        state, _ = step(state, batch)
        ref, _ = step(ref, batch)
    jax.tree.map(np.testing.assert_array_equal, jax.device_get(state), jax.device_get(ref))
    assert int(state.step) == p + answers
    assert int(vt.adam_count(state.opt_state)) == answers
    # a checkpoint made before the restart existed (AdamW's count is the step) is told apart
    assert not vt.adam_predates_restart(state.opt_state, p + answers, p)
    stale = _set_count(state.opt_state, optax.ScaleByAdamState, p + answers)
    assert vt.adam_predates_restart(stale, p + answers, p)
    assert not vt.adam_predates_restart(stale, p + answers, 0)  # no pretraining: no restart
    assert not vt.adam_predates_restart(stale, p, p)  # at the boundary: the restart is ahead


def test_weight_decay_spares_gates_norms_biases_and_learned_offsets():
    """At the default weight decay only the adapter's kernels decay: not the tanh gates, the
    norms, the biases, the encoder's positions, the soft arg-max's per-patch offsets
    (position/soft_argmax/place) or the position tokens' per-kind embeddings (where/kind)."""
    vc = dataclasses.replace(VC, position_head=True, position_objects=True, position_tokens=1,
                             position_pool="attention")  # fmt: skip
    vision = jax.tree.map(jnp.ones_like, vm.init_vision_params(CFG, vc, jax.random.PRNGKey(1)))
    params = {"lm": {"embedding": jnp.ones((4, 2))}, "vision": vision}
    tcfg = VisionTrainConfig(steps=10, learning_rate=1e-2)
    assert tcfg.weight_decay == VisionTrainConfig().weight_decay > 0
    tx = vt.make_optimizer(tcfg)
    opt = tx.init(params)
    zeros = jax.tree.map(jnp.zeros_like, params)  # no gradient: what moves is the decay
    for _ in range(2):  # the first step's rate is 0 (warm-up)
        updates, opt = tx.update(zeros, opt, params)
        params = optax.apply_updates(params, updates)
    spared = ("attn_gate", "mlp_gate", "bias", "pos", "place", "kind")
    seen = set()
    for path, leaf in jax.tree_util.tree_leaves_with_path(params["vision"]):
        names = [str(getattr(k, "key", k)) for k in path]
        name = "/".join(names)
        keeps = names[-1] in spared or any("norm" in n for n in names)
        assert keeps or names[-1] == "kernel", name
        decayed = bool(np.any(np.asarray(leaf) < 1.0))
        assert decayed == (not keeps), name
        seen.add(name)
    mask = vt.decay_mask(params)
    assert not mask["vision"]["position"]["soft_argmax"]["place"]
    assert not mask["vision"]["where"]["kind"]
    assert {"position/soft_argmax/place", "where/kind", "xattn/attn_gate", "xattn/mlp_gate",
            "encoder/pos", "where/norm/scale", "xattn/q/kernel"} <= seen  # fmt: skip
    np.testing.assert_array_equal(np.asarray(params["lm"]["embedding"]), 1.0)  # frozen


def test_blank_image_rows_teach_no_position():
    """vision_train.blank_image_p: a blank row shows no scene, so its position tokens are
    never teacher-forced from the scene's position and the position loss leaves it out."""
    from hvla_jax.vision import runner as vr

    rows = {"tokens": np.arange(40).reshape(20, 2), "images": np.full((20, 2, 2, 3), 7, np.uint8),
            "target_position": np.ones((20, 3), np.float32)}  # fmt: skip
    b = vr.make_batch(rows, 3, 64, 0, 0.5, teacher_p=1.0)
    blank = (b["images"] == 128).all(axis=(1, 2, 3))
    assert 10 < blank.sum() < 54
    np.testing.assert_array_equal(b["position_teacher"], ~blank)
    np.testing.assert_array_equal(b["position_mask"], (~blank).astype(np.float32))
    assert "position_mask" not in vr.make_batch(rows, 3, 64, 0, 0.0, teacher_p=1.0)
    rng = np.random.default_rng(1)
    mask = np.array([1, 0, 1, 1, 0, 1, 0, 1], np.float32)
    keep = mask > 0
    k = vm.NUM_OBJECT_KINDS
    for objects in (False, True):
        vc = dataclasses.replace(VC, position_head=True, position_objects=objects)
        if objects:
            pred = rng.normal(size=(8, k, 4)).astype(np.float32)
            batch = {"object_positions": rng.normal(size=(8, k, 3)).astype(np.float32),
                     "object_present": (rng.random((8, k)) < 0.5).astype(np.float32)}  # fmt: skip
        else:
            pred = rng.normal(size=(8, 3)).astype(np.float32)
            batch = {"target_position": rng.normal(size=(8, 3)).astype(np.float32)}
        masked = dict(batch, position_mask=mask)
        got = float(vm.position_loss(vc, jnp.asarray(pred), masked))
        want = float(vm.position_loss(vc, jnp.asarray(pred[keep]),
                                      {key: v[keep] for key, v in batch.items()}))  # fmt: skip
        np.testing.assert_allclose(got, want, rtol=1e-6)
        grad = jax.grad(lambda x, m=masked, v=vc: vm.position_loss(v, x, m))(jnp.asarray(pred))
        np.testing.assert_array_equal(np.asarray(grad)[~keep], 0.0)  # blank rows: no gradient
        none = dict(batch, position_mask=np.zeros(8, np.float32))
        assert float(vm.position_loss(vc, jnp.asarray(pred), none)) == 0.0


def test_preprocess_reads_every_integer_dtype_as_0_to_255():
    """Integer images of any dtype are 0..255 (like uint8), float images in [0, 1]; values
    outside those ranges (when the array is concrete) and other dtypes are refused."""
    u8 = np.array([[[[0, 128, 255]]]], np.uint8)
    want = np.asarray(vm.preprocess(jnp.asarray(u8)))
    np.testing.assert_allclose(want, u8 / 255.0 * 2.0 - 1.0, atol=1e-6)
    for dt in (np.uint16, np.int16, np.int32):
        np.testing.assert_array_equal(np.asarray(vm.preprocess(jnp.asarray(u8.astype(dt)))), want)
        traced = jax.jit(vm.preprocess)(u8.astype(dt))  # not checked, scaled all the same
        np.testing.assert_allclose(np.asarray(traced), want, atol=1e-6)
    np.testing.assert_allclose(np.asarray(vm.preprocess(jnp.asarray(u8 / 255.0, jnp.float32))),
                               want, atol=1e-6)  # fmt: skip
    with pytest.raises(ValueError, match=r"images: expected integers 0\.\.255 .*300"):
        vm.preprocess(jnp.asarray([[0, 300]], jnp.int32))
    with pytest.raises(ValueError, match=r"images: expected integers 0\.\.255 .*-1"):
        vm.preprocess(np.array([[-1, 3]], np.int16))
    with pytest.raises(ValueError, match=r"images: expected floats in \[0, 1\].*255"):
        vm.preprocess(jnp.asarray(u8, jnp.float32))  # floats on the 0..255 scale
    with pytest.raises(ValueError, match="images: expected .* got dtype bool"):
        vm.preprocess(jnp.zeros((1, 2), bool))
    params = _params()
    img = _images(2, seed=6)
    np.testing.assert_array_equal(
        np.asarray(vm.encode_images(params, VC, img.astype(jnp.int32))),
        np.asarray(vm.encode_images(params, VC, img)),
    )
