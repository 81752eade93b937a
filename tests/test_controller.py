"""The controller: Brax PPO training, resume across runs, evaluation (MJX and CPU MuJoCo),
rollout video, observation-layout refusal.

Compiling the PPO epoch (MJX step inside) takes ~1.5 min on a 2-core CPU, so one module-scoped
run trains 1,024 env steps (8 envs, 32x32 networks) and the other tests share it; the resumed
run keeps the same epoch shape and reuses the first run's executable through JAX's persistent
compilation cache (a temporary folder). Reference clips are hand-made G1 trajectories (no
retargeting, which has its own tests).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hvla_jax.control import evaluate, ppo
from hvla_jax.control import references as refs
from hvla_jax.control import tracking_env as te
from hvla_jax.errors import CheckpointError
from hvla_jax.robot import g1

STEPS = 1024  # 4 Brax training steps of 8 envs x 8 unroll x 4 minibatches


def walking_qpos(num_frames: int, fps: float = 20.0, speed: float = 0.3) -> np.ndarray:
    q = np.repeat(g1.default_qpos()[None], num_frames, 0).astype(np.float64)
    t = np.arange(num_frames) / fps
    q[:, 0] = speed * t
    swing = 0.2 * np.sin(2 * np.pi * t)
    q[:, 7 + g1.JOINT_INDEX["left_hip_pitch_joint"]] += swing
    q[:, 7 + g1.JOINT_INDEX["right_hip_pitch_joint"]] -= swing
    return q


def tiny_config(**ppo_overrides) -> ppo.ControllerConfig:
    cfg = ppo.load_config_file(
        os.path.join(os.path.dirname(__file__), "..", "experiments", "controller_ci_tiny.py")
    )
    ppo_overrides = {"num_timesteps": STEPS, **ppo_overrides}
    return dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, **ppo_overrides))


@pytest.fixture(scope="module")
def clips():
    train = refs.make_reference_set(
        [walking_qpos(30), walking_qpos(24, speed=0.2), walking_qpos(20, speed=0.0)], fps=20.0
    )
    held_out = refs.make_reference_set([walking_qpos(16, speed=0.25), walking_qpos(14)], fps=20.0)
    return train, held_out


@pytest.fixture(scope="module")
def compile_cache(tmp_path_factory):
    old = (jax.config.jax_compilation_cache_dir, jax.config.jax_persistent_cache_min_compile_time_secs)  # fmt: skip
    jax.config.update("jax_compilation_cache_dir", str(tmp_path_factory.mktemp("jax_cache")))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    yield
    jax.config.update("jax_compilation_cache_dir", old[0])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", old[1])


@pytest.fixture(scope="module")
def runs(tmp_path_factory, clips, compile_cache):
    """Run 1 trains STEPS env steps; run 2 (a separate train_controller call, as after a kill)
    continues in the same workdir to 2 x STEPS."""
    train, held_out = clips
    workdir = str(tmp_path_factory.mktemp("controller") / "run")
    logged1, logged2, start_params = [], [], []
    # the keys each call randomises the physics with (tracking_env.domain_randomize's rng)
    rand_keys: list[list[np.ndarray]] = [[], []]
    real_randomize = te.domain_randomize

    def spy(call):
        def randomize(model, rng):
            rand_keys[call].append(_raw_keys(rng))
            return real_randomize(model, rng)

        return randomize

    # the optimizer state each epoch of each call starts from / ends with (host copies)
    opt_in: list[list] = [[], []]
    opt_out: list[list] = [[], []]
    call = [0]

    with pytest.MonkeyPatch.context() as mp:
        _spy_optimizer_states(mp, opt_in, opt_out, lambda: call[0])
        mp.setattr(te, "domain_randomize", spy(0))
        r1 = ppo.train_controller(
            tiny_config(), workdir, references=train, eval_references=held_out,
            progress_fn=lambda s, m: logged1.append((s, dict(m))),
        )  # fmt: skip
        run1_dir = workdir + "_after_run1"
        shutil.copytree(workdir, run1_dir)
        mp.setattr(te, "domain_randomize", spy(1))
        call[0] = 1
        r2 = ppo.train_controller(
            tiny_config(num_timesteps=2 * STEPS), workdir, references=train,
            eval_references=held_out, progress_fn=lambda s, m: logged2.append((s, dict(m))),
            policy_params_fn=lambda s, p: start_params.append((s, jax.device_get(p))),
        )  # fmt: skip
    return {
        "workdir": workdir, "run1_dir": run1_dir, "r1": r1, "r2": r2,
        "logged1": logged1, "logged2": logged2, "start_params": start_params,
        "rand_keys": rand_keys, "opt_in": opt_in, "opt_out": opt_out,
    }  # fmt: skip


def _spy_optimizer_states(mp, opt_in, opt_out, call=lambda: 0):
    """Record (host copies) the optimizer state of every Brax PPO epoch's input and output:
    Brax passes both through ``_strip_weak_type``; ppo.train_controller wraps whatever it finds
    there, so this spy sees the state after a restored one was swapped in."""
    from brax.training.agents.ppo import train as ppo_train

    real = ppo_train._strip_weak_type

    def strip(tree):
        if isinstance(tree, tuple) and tree and isinstance(tree[0], ppo_train.TrainingState):
            host = jax.tree.map(lambda x: np.asarray(x.addressable_shards[0].data)[0],
                                tree[0].optimizer_state)  # fmt: skip
            (opt_in if len(tree) == 2 else opt_out)[call()].append(host)
        return real(tree)

    mp.setattr(ppo_train, "_strip_weak_type", strip)


@pytest.fixture(scope="module")
def evaluation(runs, clips):
    env, policy, info = evaluate.load_for_eval(runs["workdir"], references=clips[1])
    return env, policy, info, evaluate.evaluate(env, policy)


def _raw_keys(k) -> np.ndarray:
    """uint32 key data of typed or raw (Brax's) PRNG keys."""
    return np.asarray(jax.random.key_data(k) if jax.dtypes.issubdtype(k.dtype, jax.dtypes.prng_key) else k)  # fmt: skip


def _count(c) -> int:
    """The normaliser's sample count (Brax keeps it as a UInt64(hi, lo) pair)."""
    return int(c.hi) * 2**32 + int(c.lo) if hasattr(c, "lo") else int(c)


def _leaves_equal(a, b) -> bool:
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb, strict=True))  # fmt: skip


# --------------------------------------------------------------------------------------------
# Training and resuming


def test_first_run_trains_checkpoints_and_logs(runs):
    r1 = runs["r1"]
    assert r1.start_step == 0 and r1.step == STEPS
    epochs = [(s, m) for s, m in runs["logged1"] if "training/sps" in m]
    assert [s for s, _ in epochs] == [STEPS]
    metrics = epochs[-1][1]
    for k in ("training/policy_loss", "training/v_loss", "training/sps"):
        assert np.isfinite(metrics[k]), k
    assert r1.metrics["training/sps"] == metrics["training/sps"]
    ckpts = os.listdir(os.path.join(runs["run1_dir"], "checkpoints"))
    assert ckpts == [str(STEPS)]
    layout = json.load(open(os.path.join(runs["run1_dir"], ppo.LAYOUT_FILE)))
    assert layout == json.loads(json.dumps(ppo.observation_layout(tiny_config())))
    # proprio (with the pelvis linear velocity) + 2 lookahead frames
    assert layout["observation_size"]["state"] == 96 + 2 * 83


def test_training_metrics_reach_brax_with_the_episode_stats_wrappers(clips, tmp_path, monkeypatch):
    # ppo.log_training_metrics: Brax logs the training rollouts' episodes (once an epoch by
    # default) and the env wrappers carry them past the full reset; off, Playground's own
    # wrappers (the rollout test below checks both). Brax's train is replaced: no compile.
    from brax.training.agents.ppo import train as ppo_train

    seen = []

    def fake_train(**kw):
        seen.append(kw)
        raise KeyboardInterrupt  # stop before any training (nothing to save)

    monkeypatch.setattr(ppo_train, "train", fake_train)
    train, held_out = clips
    for on, every in ((True, 0), (True, 512), (False, 0)):
        cfg = tiny_config(log_training_metrics=on, training_metrics_steps=every)
        with pytest.raises(KeyboardInterrupt):
            ppo.train_controller(cfg, str(tmp_path / f"{on}{every}"), references=train,
                                 eval_references=held_out, progress_fn=lambda s, m: None)  # fmt: skip
    epoch = ppo._epoch_plan(tiny_config().ppo, 0)[2]
    assert [k["log_training_metrics"] for k in seen] == [True, True, False]
    assert [k["training_metrics_steps"] for k in seen] == [epoch, 512, epoch]
    assert [k["wrap_env_fn"].keywords["episode_stats"] for k in seen] == [True, True, False]
    assert all(k["wrap_env_fn"].func is ppo.wrap_for_training for k in seen)


def test_train_result_metrics_merge_everything_logged_at_the_last_step():
    history = [(8, {"training/sps": 1.0}), (16, {"episode/length": 30.0}),
               (16, {"training/sps": 2.0, "training/v_loss": 0.5})]  # fmt: skip
    assert ppo._last_step_metrics(history) == {
        "episode/length": 30.0, "training/sps": 2.0, "training/v_loss": 0.5,
    }  # fmt: skip
    assert ppo._last_step_metrics([]) == {}


@pytest.mark.slow  # two compiled 40-step rollouts: 80 s on the 2-core CPU
def test_episode_stats_pass_the_full_reset_and_change_nothing_else(clips):
    # ppo.wrap_for_training(episode_stats=True): the ended episode's statistics reach Brax's
    # unroll (Playground's full reset zeroes them otherwise), and the rollout is the same
    train, _ = clips
    env = ppo.make_env(tiny_config().env, train)
    steps, n = 40, 4

    def rollout(episode_stats):
        wrapped = ppo.wrap_for_training(env, episode_length=100, episode_stats=episode_stats)

        def body(state, t):
            action = 0.3 * jnp.sin(t + jnp.arange(n * env.action_size, dtype=jnp.float32))
            state = wrapped.step(state, action.reshape(n, env.action_size))
            return state, (state.obs["state"], state.reward, state.done,
                           state.info["episode_done"], state.info["episode_metrics"]["length"])  # fmt: skip

        state = wrapped.reset(jax.random.split(jax.random.PRNGKey(0), n))
        return jax.jit(lambda s: jax.lax.scan(body, s, jnp.arange(steps, dtype=jnp.float32))[1])(
            state
        )

    obs, reward, done, ep_done, length = rollout(True)
    obs0, reward0, done0, ep_done0, length0 = rollout(False)
    np.testing.assert_array_equal(obs, obs0)
    np.testing.assert_array_equal(reward, reward0)
    np.testing.assert_array_equal(done, done0)
    assert done.sum() > 0  # episodes ended (the robots fall or lose track within 40 steps)
    assert not ep_done0.any() and not (length0[done0 > 0] > 0).any()  # what the reset erased
    np.testing.assert_array_equal(ep_done, done)
    ends = length[done > 0]
    assert (ends >= 1).all() and (ends <= steps).all()


def test_second_run_starts_from_first_runs_params_and_step(runs):
    r1, r2 = runs["r1"], runs["r2"]
    assert r2.start_step == STEPS and r2.step == 2 * STEPS
    # Brax's policy_params_fn before any update: the restored checkpoint, not a fresh init.
    step0, params0 = runs["start_params"][0]
    assert step0 == STEPS
    assert _leaves_equal(params0, r1.params)
    # progress and checkpoints continue the step count; training moved the params.
    assert [s for s, m in runs["logged2"] if "training/sps" in m] == [2 * STEPS]
    assert sorted(int(s) for s in os.listdir(os.path.join(runs["workdir"], "checkpoints"))) == [
        STEPS, 2 * STEPS,
    ]  # fmt: skip
    assert not _leaves_equal(r2.params[1], r1.params[1])
    # The normaliser's observation count grew across the two runs.
    assert _count(r2.params[0].count) > _count(r1.params[0].count) > 0


def test_both_calls_randomise_the_physics_from_the_config_seed(runs):
    """train_controller hands Brax ppo._fixed_randomization: the resumed call trains on the
    physics the first call did (and so compiles the same epoch), drawn from ppo.seed, although
    Brax's own key moves on with the step count."""
    first, second = runs["rand_keys"]
    assert first and len(first) == len(second)
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a, b)
    seed = tiny_config().ppo.seed
    want = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), 0), first[0].shape[0])
    np.testing.assert_array_equal(first[0], _raw_keys(want))


def test_a_finished_run_loads_instead_of_training(runs, clips):
    r = ppo.train_controller(
        tiny_config(num_timesteps=2 * STEPS), runs["workdir"], references=clips[0],
        eval_references=clips[1], progress_fn=lambda *a: pytest.fail("trained again"),
    )  # fmt: skip
    assert r.step == 2 * STEPS and r.wall_s == 0.0
    assert _leaves_equal(r.params, runs["r2"].params)


def _adam(opt_state):
    """The ScaleByAdamState inside an optax state (Brax's: clip_by_global_norm, then adam)."""
    import optax

    is_adam = lambda x: isinstance(x, optax.ScaleByAdamState)  # noqa: E731
    found = [x for x in jax.tree.leaves(opt_state, is_leaf=is_adam) if is_adam(x)]
    assert len(found) == 1, opt_state
    return found[0]


def _adam_updates(p: ppo.PPOConfig, env_steps: int) -> int:
    """Adam steps Brax's PPO takes in ``env_steps``: per training step, num_updates_per_batch
    passes over num_minibatches minibatches."""
    steps = env_steps // (p.batch_size * p.unroll_length * p.num_minibatches)
    return steps * p.num_updates_per_batch * p.num_minibatches


def _saved_optimizer(workdir: str):
    """The optimizer state {"paths", "leaves"} of ``workdir``'s latest checkpoint (None: none)."""
    ckpt = ppo._checkpointer(tiny_config(), workdir, read_only=True)
    try:
        return ppo._restore_latest_state(workdir, tiny_config(), ppo.read_layout(workdir), ckpt)[2]
    finally:
        ckpt.close()


def test_resumed_run_trains_on_from_the_saved_optimizer_state(runs):
    """Brax builds a fresh optimizer state in every train call; train_controller checkpoints
    the one each epoch ends with and hands the resumed call's first epoch the saved one: Adam's
    step count and moments go on as in one run, not from 0."""
    n = _adam_updates(tiny_config().ppo, STEPS)
    (in1, in2), (out1, out2) = runs["opt_in"], runs["opt_out"]
    assert len(in1) == len(out1) == len(in2) == len(out2) == 1  # one epoch per call
    assert int(_adam(in1[0]).count) == 0 and int(_adam(out1[0]).count) == n == 16
    assert int(_adam(in2[0]).count) == n  # not 0
    assert _leaves_equal(in2[0], out1[0])  # count, mu and nu, bit for bit
    assert max(float(np.abs(x).max()) for x in jax.tree.leaves(_adam(in2[0]).nu)) > 0
    assert int(_adam(out2[0]).count) == 2 * n
    # what each call's checkpoint holds: the state its last epoch ended with
    for workdir, want in ((runs["run1_dir"], out1[0]), (runs["workdir"], out2[0])):
        saved = _saved_optimizer(workdir)
        assert _leaves_equal(saved["leaves"], jax.tree.leaves(want))
        paths = [jax.tree_util.keystr(k) for k, _ in jax.tree_util.tree_flatten_with_path(want)[0]]
        assert saved["paths"] == paths


def _without_optimizer_state(src: str, dst: str) -> None:
    """A copy of work directory ``src`` with checkpoints as runs wrote them before optimizer
    states were checkpointed: (normalizer, policy, value) and extra env_steps and layout."""
    from hvla_jax.checkpoint import Checkpointer

    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("checkpoints"))
    cfg, layout = ppo.read_config(src), ppo.read_layout(src)
    template = ppo.init_params(cfg.ppo, layout)
    old = ppo._checkpointer(cfg, src, read_only=True)
    new = Checkpointer(dst, ppo.to_dict(cfg), must_match=ppo.MUST_MATCH)
    try:
        for step in old.manager.all_steps():
            params, opt, extra = ppo._restore_step(old, template, step)
            assert opt is not None
            new.save(step, ppo._params_tree(params),
                     extra={k: extra[k] for k in ("env_steps", "layout")})  # fmt: skip
    finally:
        old.close()
        new.close()


# full suite only (about 30 s of training): the resume with the saved Adam state is in CI
@pytest.mark.slow
def test_a_checkpoint_without_optimizer_state_resumes_with_a_fresh_adam(runs, clips, tmp_path):
    """Checkpoints written before optimizer states were still load and resume: Adam starts
    afresh, with a printed note; the resumed run's checkpoint then holds the state."""
    old = str(tmp_path / "old")
    _without_optimizer_state(runs["run1_dir"], old)
    assert _saved_optimizer(old) is None
    for workdir in (old, runs["run1_dir"]):  # either kind loads as a policy
        _, params, _, step = ppo.load_policy(workdir)
        assert step == STEPS and _leaves_equal(params, runs["r1"].params)
    printed: list[str] = []
    opt_in: list[list] = [[]]
    with pytest.MonkeyPatch.context() as mp:
        _spy_optimizer_states(mp, opt_in, [[]])
        r = ppo.train_controller(
            tiny_config(num_timesteps=2 * STEPS), old, references=clips[0],
            eval_references=clips[1], progress_fn=lambda *a: None, print_fn=printed.append,
        )  # fmt: skip
    assert (r.start_step, r.step) == (STEPS, 2 * STEPS)
    assert any("no optimizer state" in m and "Adam" in m and "restart" in m for m in printed)
    assert int(_adam(opt_in[0][0]).count) == 0
    n = _adam_updates(tiny_config().ppo, STEPS)
    assert int(_saved_optimizer(old)["leaves"][0]) == n  # the count (Brax's first leaf)


def test_a_restored_optimizer_state_replaces_the_fresh_one_only_where_it_fits():
    """ppo._OptimizerHook on a hand-made replicated TrainingState: the first epoch input gets
    the restored leaves (with the fresh ones' sharding), later ones pass through; a state of
    other shapes is left fresh with a note; epoch outputs are read back at their step."""
    import optax
    from brax.training import types
    from brax.training.agents.ppo import train as ppo_train

    def flat(state):
        f = jax.tree_util.tree_flatten_with_path(state)[0]
        return {"paths": [jax.tree_util.keystr(k) for k, _ in f],
                "leaves": [np.asarray(x) for _, x in f]}  # fmt: skip

    ppo._brax_jax_compat()
    opt = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(1e-3))
    params = {"w": jnp.ones((3,))}
    fresh = opt.init(params)
    ts = ppo_train.TrainingState(
        optimizer_state=fresh, params=params, normalizer_params={},
        env_steps=types.UInt64(hi=jnp.uint32(0), lo=jnp.uint32(64)),
    )  # fmt: skip
    ts = jax.device_put_replicated(ts, jax.local_devices()[:1])
    saved = jax.tree.map(lambda x: x + 7, fresh)
    printed: list[str] = []
    hook = ppo._OptimizerHook(flat(saved), printed.append)
    strip = hook.wrap(lambda tree: tree, ppo_train.TrainingState)
    # a Brax that never passes its epochs through the hook: said once, after the first epoch
    unused = ppo._OptimizerHook(flat(saved), printed.append)
    assert "never handed to Brax: Adam restarted" in unused.missed() and unused.missed() is None
    assert "could not be read" in ppo._OptimizerHook(None, printed.append).missed()
    (got, env) = strip((ts, "env"))
    assert env == "env" and int(_adam(got.optimizer_state).count[0]) == 7
    np.testing.assert_array_equal(np.asarray(_adam(got.optimizer_state).mu["w"]), 7.0)
    for a, b in zip(jax.tree.leaves(got.optimizer_state), jax.tree.leaves(ts.optimizer_state),
                    strict=True):  # fmt: skip
        assert a.sharding == b.sharding and a.dtype == b.dtype
    assert strip((ts, "env"))[0] is ts and not printed  # the first epoch only
    assert hook.latest(64) is None  # no epoch output yet
    strip((got, "env", {}))
    assert hook.missed() is None  # swapped in, and read back
    leaves, info = hook.latest(64)
    assert int(leaves["000"]) == 7 and info["shapes"][1] == [3] and hook.latest(32) is None
    other = ppo._OptimizerHook(flat(opt.init({"w": jnp.ones((4,))})), printed.append)
    assert other.wrap(lambda tree: tree, ppo_train.TrainingState)((ts, "env"))[0] is ts
    assert "Adam's moments and step count restart" in printed[-1]


def test_resumed_calls_get_well_mixed_seeds_and_a_fresh_run_its_own():
    assert ppo._run_seed(5, 0) == 5  # a fresh run: as before (bit-identical results)
    seeds = {ppo._run_seed(0, d) for d in (1024, 2048, 2**32, 2**32 + 1024, 2**33)}
    assert len(seeds) == 5 and all(0 <= s < 2**31 for s in seeds)
    assert ppo._run_seed(0, 1024) == ppo._run_seed(0, 1024) != ppo._run_seed(1, 1024)


def test_batch_size_must_split_over_the_local_devices(monkeypatch):
    p = dataclasses.replace(tiny_config().ppo, batch_size=6, num_minibatches=4, num_envs=8)
    monkeypatch.setattr(jax, "local_device_count", lambda *a: 4)
    with pytest.raises(ValueError, match=r"ppo\.batch_size \(6\).*4 local devices"):
        ppo._check_ppo(p)
    ppo._check_ppo(dataclasses.replace(p, max_devices_per_host=2))  # 6 rows over 2 devices


def test_resuming_with_other_training_clips_or_seed_is_refused(runs, tmp_path):
    """ppo.seed (the domain randomisation) and the motion settings that pick the training
    clips must match to resume; the cache folder, the retargeting batch, the eval clips and the
    schedule may change."""
    work = str(tmp_path / "w")
    shutil.copytree(runs["run1_dir"], work)
    cfg = tiny_config()
    for field, value in (("ppo.seed", 1), ("motions.source", "/data/other"),
                         ("motions.max_train_clips", 4), ("motions.num_clips", 10),
                         ("motions.retarget_clip_steps", 10),
                         ("motions.retarget_foot_slide", 0.1)):  # fmt: skip
        section, name = field.split(".")
        other = dataclasses.replace(
            cfg, **{section: dataclasses.replace(getattr(cfg, section), **{name: value})}
        )
        with pytest.raises(CheckpointError, match=rf"{field}: checkpoint"):
            ppo._checkpointer(other, work)
    ok = dataclasses.replace(
        cfg, motions=dataclasses.replace(cfg.motions, cache_dir=str(tmp_path / "cache"),
                                         retarget_batch=3, max_eval_clips=7, eval_split="val"),
        ppo=dataclasses.replace(cfg.ppo, num_timesteps=5 * STEPS),
    )  # fmt: skip
    ppo._checkpointer(ok, work).close()


def test_train_without_config_continues_with_the_workdirs_own(runs, tmp_path):
    """``hvla controller train --workdir W`` (no --config) on a run: its config.json, with
    --set and the flags on top; a new workdir: the defaults."""
    from hvla_jax import control_commands

    work = str(tmp_path / "w")
    shutil.copytree(runs["run1_dir"], work)
    args = argparse.Namespace(workdir=work, config=None, set=["ppo.learning_rate=0.001"],
                              data=None, cache_dir=None, timesteps=2 * STEPS, num_envs=None)  # fmt: skip
    cfg = control_commands._config(args, saved=False)
    want = tiny_config(num_timesteps=2 * STEPS, learning_rate=0.001)
    assert cfg == want
    args.workdir, args.set, args.timesteps = str(tmp_path / "new"), [], None
    assert control_commands._config(args, saved=False) == ppo.ControllerConfig()


def test_epoch_plan_keeps_epoch_length_and_stops_at_num_timesteps():
    p = tiny_config().ppo  # one training step = 256 env steps
    assert ppo._epoch_plan(p, 0) == (1024, 2, 1024)
    p2 = dataclasses.replace(p, num_timesteps=2048)
    assert ppo._epoch_plan(p2, 1024) == (1024, 2, 1024)  # the resumed run compiles run 1's epoch
    assert ppo._epoch_plan(dataclasses.replace(p, num_timesteps=1300), 1024) == (512, 2, 512)
    assert ppo._epoch_plan(p2, 2048)[0] == 0
    p3 = dataclasses.replace(p, num_timesteps=4096, num_evals=3)
    assert ppo._epoch_plan(p3, 0) == (4096, 3, 2048)


def test_replicated_state_has_the_sharding_of_brax_epoch_outputs():
    """Brax's PPO puts its training state on the devices with ``device_put_replicated`` (which
    jax 0.10 removed; ``ppo._brax_jax_compat`` restores it). Its arrays must be laid out as
    the pmapped epoch's outputs are, or XLA compiles the whole epoch a second time on its
    second call."""
    from brax.training.agents.ppo import train as ppo_train

    ppo._brax_jax_compat()
    devices = jax.local_devices()[:1]
    x = jax.device_put_replicated({"w": jnp.ones((3, 2)), "n": jnp.zeros((), jnp.int32)}, devices)
    assert x["w"].shape == (1, 3, 2) and x["n"].shape == (1,)
    epoch = jax.pmap(
        lambda t: jax.tree.map(lambda v: v + 1, t), axis_name=ppo_train._PMAP_AXIS_NAME
    )
    y = epoch(x)
    for a, b in zip(jax.tree.leaves(x), jax.tree.leaves(y), strict=True):
        assert a.sharding == b.sharding


def test_bad_ppo_config_is_refused(tmp_path, clips):
    with pytest.raises(ValueError, match="multiple of num_envs"):
        ppo.train_controller(tiny_config(num_envs=7), str(tmp_path), references=clips[0])


# --------------------------------------------------------------------------------------------
# Evaluation


def test_evaluation_metrics_are_finite_and_in_mm(evaluation):
    env, _, info, res = evaluation
    assert info["step"] == 2 * STEPS
    for sim in ("mjx", "mujoco_cpu"):
        m = res[sim]
        assert set(evaluate.METRIC_KEYS) <= set(m)
        for k in evaluate.METRIC_KEYS:
            assert np.isfinite(m[k]), (sim, k)
        # a barely trained policy: off by centimetres to decimetres, not metres or microns
        assert 1.0 < m["mpjpe_mm"] < 1000.0, m
        assert 0.0 < m["pa_mpjpe_mm"] <= m["mpjpe_mm"] + 1e-6, m
        assert m["vel_error_mm_s"] > 0 and m["accel_error_mm_s2"] > 0
        assert 0.0 <= m["success_rate"] <= 1.0 and 0.0 < m["tracked_fraction"] <= 1.0
        assert m["num_clips"] == 2 and m["frames"] == int(np.asarray(env.references.lengths).sum())


def test_tracking_metrics_count_frames_until_the_first_termination():
    """Clip 0 (10 frames) falls at frame 5 and is off by a metre after; clip 1 (8 frames, padded
    to 10) is 10 mm off throughout and finishes: frames 0-4 and 0-7 count."""
    from types import SimpleNamespace

    rng = np.random.default_rng(0)
    target = rng.normal(size=(2, 10, 15, 3))
    kp = target.copy()
    kp[0, 5:] += 1.0
    kp[1, :, :, 0] += 0.010
    fall = np.zeros((2, 10), bool)
    fall[0, 5] = True
    fall[1, 9] = True  # past clip 1's end: not a termination
    z = np.zeros((2, 10), bool)
    rollout = {"keypoints": kp, "fall": fall, "lost": z, "nan": z,
               "lengths": np.array([10, 8]), "clips": np.array([0, 1])}  # fmt: skip
    m = evaluate.tracking_metrics(rollout, SimpleNamespace(keypoints=target), fps=50.0)
    assert m["tracked_fraction"] == pytest.approx(13 / 18)
    assert m["success_rate"] == 0.5 and m["fall_rate"] == 0.5 and m["lost_rate"] == 0.0
    assert m["ended_fall_rate"] == 0.5 and m["ended_lost_rate"] == 0.0
    assert m["mpjpe_mm"] == pytest.approx(10.0 * 8 / 13, rel=1e-4)
    assert m["frames"] == 18 and m["num_clips"] == 2
    # lost track at frame 3, a fall after it: the episode ended on lost track
    lost = z.copy()
    lost[0, 3] = True
    m2 = evaluate.tracking_metrics(
        {**rollout, "lost": lost}, SimpleNamespace(keypoints=target), 50.0
    )
    assert m2["fall_rate"] == 0.5 and m2["lost_rate"] == 0.5  # each at some frame
    assert m2["ended_fall_rate"] == 0.0 and m2["ended_lost_rate"] == 0.5
    # PHC's convention: the clips that succeed only (clip 1, 10 mm throughout)
    assert m["success"]["mpjpe_mm"] == pytest.approx(10.0, rel=1e-4)
    assert m["vel_error_mm_frame"] == pytest.approx(m["vel_error_mm_s"] / 50.0)
    assert m["accel_error_mm_frame2"] == pytest.approx(m["accel_error_mm_s2"] / 2500.0)
    rollout["fall"] = np.ones((2, 10), bool)
    assert (
        evaluate.tracking_metrics(rollout, SimpleNamespace(keypoints=target), 50.0)["success"]
        is None
    )


@pytest.fixture(scope="module")
def untrained_env(clips):
    """An evaluation env on the held-out clips, without training."""
    return ppo.make_env(tiny_config().env, clips[1], evaluation=True)


def _zero_policy(obs, key):
    return jnp.zeros(g1.NU), None


def test_replaying_the_reference_scores_zero(untrained_env):
    """The replayed keypoints are the FK of the reference qpos, scored against the reference
    keypoints: ~0 mm for a consistent set, the shift for keypoints moved by a metre."""
    env = untrained_env
    m = evaluate.reference_metrics(env)
    assert m["mpjpe_mm"] < 0.1 and m["vel_error_mm_s"] < 1.0 and m["success_rate"] == 1.0, m
    shifted = copy.copy(env)
    ref = env.references
    shifted._ref = ref.replace(keypoints=ref.keypoints + jnp.array([1.0, 0.0, 0.0]))
    m = evaluate.reference_metrics(shifted)
    assert m["mpjpe_mm"] == pytest.approx(1000.0, abs=1.0), m
    assert m["vel_error_mm_s"] < 1.0  # a constant shift: velocities still agree


def test_cpu_mujoco_flags_a_diverged_state_instead_of_resetting_it(untrained_env):
    """mj_step would put a NaN/Inf state back at qpos0 (finite, at the origin) and go on; the
    stepper flags it as nan, keeps flagging it, and leaves the env's own model unchanged."""
    env = untrained_env
    flags = int(env.mj_model.opt.disableflags)
    stepper = evaluate.MujocoStepper(env, _zero_policy)
    ref = env.references
    kp = np.asarray(ref.keypoints)[0, 1]
    stepper.reset(np.asarray(ref.qpos)[0, 0], np.asarray(ref.qvel)[0, 0], 0, jax.random.PRNGKey(0))
    assert not stepper.step(ref, jax.random.PRNGKey(1), kp)[3]  # a sound step is not flagged
    stepper.data.qvel[6] = np.inf
    q, fall, lost, nan = stepper.step(ref, jax.random.PRNGKey(2), kp)
    assert nan and not np.isfinite(q).all()
    assert stepper.step(ref, jax.random.PRNGKey(3), kp)[3]  # stays flagged
    assert int(env.mj_model.opt.disableflags) == flags
    # a reset starts sound again
    stepper.reset(np.asarray(ref.qpos)[0, 0], np.asarray(ref.qvel)[0, 0], 0, jax.random.PRNGKey(0))
    assert not stepper.step(ref, jax.random.PRNGKey(1), kp)[3]


def test_cpu_mujoco_starts_within_the_joint_limits_as_mjx_does(untrained_env):
    """A reference qpos past a joint limit starts clipped to it in both simulators."""
    env = untrained_env
    ref = env.references
    q0 = np.asarray(ref.qpos)[0, 0].copy()
    lo, hi = np.asarray(env._lower), np.asarray(env._upper)
    q0[g1.ROOT_QPOS] = hi[0] + 0.3  # the first joint 0.3 rad past its upper limit
    q0[g1.ROOT_QPOS + 1] = lo[1] - 0.2
    stepper = evaluate.MujocoStepper(env, _zero_policy)
    got = stepper.reset(q0, np.asarray(ref.qvel)[0, 0], 0, jax.random.PRNGKey(0))
    assert got[g1.ROOT_QPOS] == pytest.approx(hi[0]) and got[g1.ROOT_QPOS + 1] == pytest.approx(
        lo[1]
    )
    np.testing.assert_array_equal(got[g1.ROOT_QPOS + 2 :], q0[g1.ROOT_QPOS + 2 :])
    np.testing.assert_array_equal(stepper.data.ctrl, got[g1.ROOT_QPOS :])
    clipped = ref.replace(qpos=ref.qpos.at[0, 0].set(jnp.asarray(q0)))
    mjx_env = copy.copy(env)
    mjx_env._ref = clipped
    state = jax.jit(mjx_env.reset_at)(jax.random.PRNGKey(0), 0, 0)
    assert float(env._config.init_noise.joint_pos) == 0.0  # an evaluation env: no noise
    np.testing.assert_allclose(np.asarray(state.data.qpos), got, atol=1e-6)


def test_cpu_mujoco_matches_mjx_at_the_start(evaluation):
    """Both start in the reference state; the first control step (same observation function,
    same policy, different engines) lands within a few millimetres."""
    env, _, _, res = evaluation
    a, b = res["rollouts"]["mjx"], res["rollouts"]["mujoco_cpu"]
    ref0 = np.asarray(env.references.keypoints)[:, 0]
    np.testing.assert_allclose(a["keypoints"][:, 0], ref0, atol=1e-4)
    np.testing.assert_allclose(b["keypoints"][:, 0], ref0, atol=1e-4)
    gap = np.linalg.norm(a["keypoints"][:, 1] - b["keypoints"][:, 1], axis=-1).max()
    assert gap < 0.005, gap


def test_eval_reads_the_motions_of_the_config_it_is_given(runs, clips, monkeypatch):
    """``hvla controller eval --set motions.max_eval_clips=7``: the overridden motions are the
    ones loaded, not the run's saved ones."""
    from hvla_jax import config as config_lib

    seen = []
    monkeypatch.setattr(
        ppo, "load_references", lambda m, **kw: seen.append(m) or {"eval": clips[1]}
    )
    cfg = config_lib.override(ppo.read_config(runs["workdir"]), ["motions.max_eval_clips=7"])
    evaluate.load_for_eval(runs["workdir"], cfg)
    evaluate.load_for_eval(runs["workdir"])
    assert [m.max_eval_clips for m in seen] == [
        7,
        ppo.read_config(runs["workdir"]).motions.max_eval_clips,
    ]


def test_rollout_video(evaluation, tmp_path):
    from hvla_jax.control import rollout

    env, _, _, res = evaluation
    path = rollout.save_rollout_video(
        str(tmp_path / "clip0.gif"), res["rollouts"]["mjx"], env.references, 0,
        stride=4, height=64, width=80,
    )  # fmt: skip
    import imageio.v2 as imageio

    frames = imageio.mimread(path)
    assert len(frames) >= 2 and frames[0].shape[:2] == (64, 80)


# --------------------------------------------------------------------------------------------
# Bad input (item 8)


def test_policy_with_another_observation_layout_is_refused(runs, clips):
    other = tiny_config()
    other = dataclasses.replace(other, env=dataclasses.replace(other.env, lookahead=(1, 2, 5)))
    with pytest.raises(CheckpointError) as e:
        evaluate.load_for_eval(runs["workdir"], other, references=clips[1])
    msg = str(e.value)
    assert ppo.LAYOUT_FILE in msg and runs["workdir"] in msg
    assert "observation_size" in msg and "lookahead: checkpoint [1, 5], this env [1, 2, 5]" in msg
    # Training on in that workdir with another env is refused by the saved config.
    with pytest.raises(CheckpointError, match=r"config.json.*env.lookahead"):
        ppo.train_controller(other, runs["workdir"], references=clips[0])


def test_checkpoint_whose_saved_layout_differs_is_refused(runs, tmp_path):
    """A checkpoint written by another code version (its layout file edited) is refused
    before its arrays are read."""
    wd = str(tmp_path / "copy")
    shutil.copytree(runs["run1_dir"], wd)
    path = os.path.join(wd, ppo.LAYOUT_FILE)
    layout = json.load(open(path))
    layout["observation_size"]["state"] += 3
    json.dump(layout, open(path, "w"))
    with pytest.raises(CheckpointError, match=r"observation_layout.json.*observation_size"):
        ppo.load_policy(wd, expected_layout=ppo.observation_layout(tiny_config()))
    with pytest.raises(CheckpointError, match="not a training work directory"):
        ppo.load_policy(str(tmp_path))


def test_bad_reference_motions_are_refused():
    q = walking_qpos(30)
    q[5, 10] = np.nan
    with pytest.raises(ValueError, match=r"qpos\[0\].*non-finite"):
        refs.make_reference_set([q], fps=20.0)
    q = walking_qpos(30)
    q[2, 7 + g1.JOINT_INDEX["right_knee_joint"]] = -1.0
    with pytest.raises(ValueError, match=r"right_knee_joint.*within"):
        refs.make_reference_set([q], fps=20.0)
    short = refs.make_reference_set([walking_qpos(3)], fps=20.0)
    with pytest.raises(ValueError, match="expected at least 7"):
        ppo.make_env(tiny_config().env, short)


def test_reference_cache_is_made_once(tmp_path, monkeypatch):
    calls = []
    real = ppo._retarget_split

    def fake_retarget(clips, m, print_fn):
        calls.append(len(clips))
        if not clips:
            return real(clips, m, print_fn)  # the empty case, no solver run
        q = np.stack([walking_qpos(m.max_frames) for _ in clips]).astype(np.float32)
        return {"qpos": q, "lengths": np.full(len(clips), m.max_frames, np.int32),
                "ids": np.array([i for i, _ in clips]), "error_mm": np.zeros(len(clips))}  # fmt: skip

    monkeypatch.setattr(ppo, "_retarget_split", fake_retarget)
    m = dataclasses.replace(tiny_config().motions, num_clips=40)
    a = ppo.load_references(m, workdir=str(tmp_path), print_fn=lambda s: None)
    b = ppo.load_references(m, workdir=str(tmp_path), print_fn=lambda s: None)
    assert len(calls) == 2  # train and eval split, first call only
    assert os.path.exists(ppo.reference_cache_path(m, str(tmp_path)))
    np.testing.assert_array_equal(np.asarray(a["train"].qpos), np.asarray(b["train"].qpos))
    assert not set(a["train_ids"].tolist()) & set(a["eval_ids"].tolist())  # held-out is held out
    none = dataclasses.replace(m, num_clips=3)  # no test-split clip among the first 3
    with pytest.raises(ValueError, match="no eval clips"):
        ppo.load_references(none, workdir=str(tmp_path), print_fn=lambda s: None)


def test_foot_slide_weight_reaches_the_retargeter_and_keys_the_cache(monkeypatch):
    """motions.retarget_foot_slide is solved with and keys the reference cache; at its default
    the key is the one caches made before the field existed have (the default's weight)."""
    from hvla_jax.robot import retarget as rt

    m = tiny_config().motions
    assert m.retarget_foot_slide == ppo.LEGACY_FOOT_SLIDE == rt.RetargetConfig().foot_slide
    old = "a37564dbd296"  # this config's cache key before the field existed (87282ab)
    assert ppo._motion_key(m) == old
    firm = dataclasses.replace(m, retarget_foot_slide=0.1)
    assert ppo._motion_key(firm) != old
    seen = []

    def spy(joints, lengths, fps, config):
        seen.append(config.foot_slide)
        raise RuntimeError("stop")

    monkeypatch.setattr(rt, "retarget_batch", spy)
    clip = np.zeros((firm.max_frames, 15, 3), np.float32)
    with pytest.raises(RuntimeError, match="stop"):
        ppo._retarget_split([(0, clip)], firm, print_fn=lambda s: None)
    assert seen == [0.1]


def test_a_run_from_before_the_foot_slide_field_resumes_at_its_legacy_weight(runs, tmp_path):
    work = str(tmp_path / "w")
    shutil.copytree(runs["run1_dir"], work)
    path = os.path.join(work, "config.json")
    with open(path) as f:
        saved = json.load(f)
    saved["motions"].pop("retarget_foot_slide")  # as config.json was written before it
    with open(path, "w") as f:
        json.dump(saved, f)
    ppo._checkpointer(tiny_config(), work).close()  # the legacy weight: resumes
    firm = tiny_config()
    firm = dataclasses.replace(
        firm, motions=dataclasses.replace(firm.motions, retarget_foot_slide=0.03)
    )
    with pytest.raises(CheckpointError, match="motions.retarget_foot_slide: checkpoint"):
        ppo._checkpointer(firm, work)


def test_a_bad_clip_in_the_reference_cache_is_named_with_the_file_and_clip_id(tmp_path):
    from hvla_jax.errors import MotionDataError

    m = tiny_config().motions
    path = ppo.reference_cache_path(m, str(tmp_path))
    os.makedirs(os.path.dirname(path))

    def write(eval_q, eval_lengths):
        q = np.stack([walking_qpos(20)] * 2).astype(np.float32)
        np.savez(path, train_qpos=q, train_lengths=np.array([20, 20]), train_ids=np.array([3, 5]),
                 eval_qpos=eval_q, eval_lengths=np.asarray(eval_lengths), eval_ids=np.array([7, 9]),
                 fps=np.float64(20.0), config=np.array("{}"))  # fmt: skip

    bad = np.stack([walking_qpos(20)] * 2).astype(np.float32)
    bad[1, 4, 10] = np.nan
    write(bad, [20, 20])
    with pytest.raises(MotionDataError, match=r"eval_qpos\[1\]: clip id 9 .*non-finite") as e:
        ppo.load_references(m, workdir=str(tmp_path), print_fn=lambda s: None)
    assert e.value.path == path and e.value.field == "eval_qpos[1]"
    write(np.stack([walking_qpos(20)] * 2).astype(np.float32), [20, 4])  # clip 9: too short
    with pytest.raises(
        MotionDataError, match=r"references_.*npz: eval_qpos\[1\]: clip id 9 .*at least"
    ):
        ppo.load_references(m, workdir=str(tmp_path), print_fn=lambda s: None)


def test_rollout_stride_below_one_is_refused(capsys):
    from hvla_jax import control_commands
    from hvla_jax.control import rollout

    parser = argparse.ArgumentParser()
    control_commands.add_controller_parser(parser.add_subparsers(dest="command"))
    base = ["controller", "rollout", "--workdir", "w", "--out", "v.gif"]
    assert parser.parse_args(base + ["--stride", "3"]).stride == 3
    for bad in ("0", "-2", "x"):
        with pytest.raises(SystemExit):
            parser.parse_args(base + ["--stride", bad])
        assert "argument --stride: expected an integer >= 1" in capsys.readouterr().err
    args = parser.parse_args(base)
    args.stride = 0  # set past the parser: refused before anything loads
    with pytest.raises(ValueError, match="--stride 0: expected an integer >= 1"):
        control_commands.rollout(args)
    with pytest.raises(ValueError, match="--stride -1"):
        rollout.save_rollout_video("v.gif", {}, None, stride=-1)


def test_cli_arguments():
    from hvla_jax import control_commands

    parser = argparse.ArgumentParser()
    control_commands.add_controller_parser(parser.add_subparsers(dest="command"))
    a = parser.parse_args(["controller", "train", "--workdir", "w", "--config", "c.py",
                           "--set", "ppo.num_envs=64", "--timesteps", "1000"])  # fmt: skip
    assert (a.controller_command, a.workdir, a.timesteps) == ("train", "w", 1000)
    a = parser.parse_args(["controller", "eval", "--workdir", "w", "--out", "m.json"])
    assert a.controller_command == "eval" and not a.no_cpu_mujoco
    a = parser.parse_args(["controller", "rollout", "--workdir", "w", "--out", "v.mp4"])
    assert a.sim == "mjx" and a.clip == 0
    a.config, a.set = None, ["ppo.num_envs=64", "env.lookahead=[1,2]"]
    a.timesteps = a.num_envs = a.data = a.cache_dir = None
    cfg = control_commands._config(a, saved=False)
    assert cfg.ppo.num_envs == 64 and cfg.env.lookahead == (1, 2)


def test_run_tracks_a_new_motion_with_the_trained_policy(runs, tmp_path):
    """``hvla run``'s physics stage: a retargeted motion the policy never saw, in CPU MuJoCo,
    with the metrics, the video and the error plot."""
    import argparse

    from hvla_jax import run_commands

    qpos = walking_qpos(20, speed=0.15)
    args = argparse.Namespace(controller=runs["workdir"], sim="mujoco", seed=0)
    roll, references, metrics = run_commands._track(args, qpos, 20.0)
    assert references.num_clips == 1
    assert roll["keypoints"].shape[0] == 1 and np.isfinite(roll["keypoints"]).all()
    for k in ("mpjpe_mm", "pa_mpjpe_mm", "tracked_fraction", "fall_rate"):
        assert np.isfinite(metrics[k])
    assert metrics["sim"] == "mujoco" and metrics["policy_env_steps"] == 2 * STEPS
    plot = str(tmp_path / "err.png")
    run_commands._error_plot(plot, roll, references)
    assert os.path.getsize(plot) > 0


# full suite only: `hvla eval vision --controller` end to end; its parts
# (retargeting, CPU MuJoCo tracking, tracked_keypoints) have tests of their own
@pytest.mark.slow
def test_vision_physics_tracker_judges_the_robot(runs):
    """``hvla eval vision --controller``: motions retargeted in one batch and tracked in CPU
    MuJoCo; the robot's keypoints at the human scale, or None where it did not finish (a fall,
    lost track, or a motion too short to track)."""
    from data_pipelines.synthetic import generate_clip
    from hvla_jax.clip import canonicalize
    from hvla_jax.vision_commands import _physics_tracker

    motions = [canonicalize(generate_clip(i, seed=1).joints[:40]) for i in range(2)]
    motions.append(motions[0][:3])  # 0.15 s: shorter than the controller's lookahead
    kps, fps = _physics_tracker(runs["workdir"], 20.0)(motions)
    assert fps == 50.0 and len(kps) == 3 and kps[2] is None
    for kp in kps[:2]:
        assert kp is None or (kp.shape[1:] == (15, 3) and np.isfinite(kp).all() and len(kp) > 50)


def test_robot_keypoints_go_back_to_the_human_scale():
    from data_pipelines.synthetic import generate_clip
    from hvla_jax import skeleton
    from hvla_jax.clip import canonicalize
    from hvla_jax.robot import retarget
    from hvla_jax.run_commands import to_human_scale

    joints = canonicalize(generate_clip(3, seed=1).joints[:60])
    targets, _, scale = retarget.scale_to_g1(jnp.asarray(joints), jnp.ones(60, bool), 20.0)
    back = to_human_scale(np.asarray(targets), float(scale), joints)
    root = skeleton.ROOT
    np.testing.assert_allclose(back[:, root, :2], joints[:, root, :2], atol=1e-5)
    feet = list(skeleton.FEET)
    assert abs(back[:, feet, 2].min() - joints[:, feet, 2].min()) < 1e-5


def test_tracked_keypoints_are_none_after_a_termination_and_human_scale_otherwise():
    """The physics verdict of ``hvla eval vision --controller`` / ``hvla run`` on a built
    rollout: a clip that fell is None; one that finished (a flag past its end does not count)
    comes back at the human scale, cut to its length."""
    from data_pipelines.synthetic import generate_clip
    from hvla_jax.clip import canonicalize
    from hvla_jax.robot import retarget
    from hvla_jax.run_commands import to_human_scale, tracked_keypoints

    joints = canonicalize(generate_clip(3, seed=1).joints[:30])
    targets, _, scale = retarget.scale_to_g1(jnp.asarray(joints), jnp.ones(30, bool), 20.0)
    kp = np.stack([np.asarray(targets)] * 2)
    fall = np.zeros((2, 30), bool)
    fall[0, 12] = True
    fall[1, 28] = True  # clip 1 is 25 frames long
    z = np.zeros((2, 30), bool)
    rollout = {"keypoints": kp, "fall": fall, "lost": z, "nan": z, "lengths": np.array([30, 25])}
    assert tracked_keypoints(rollout, 0, float(scale), joints) is None
    got = tracked_keypoints(rollout, 1, float(scale), joints)
    assert got.shape == (25, 15, 3)
    np.testing.assert_allclose(got, to_human_scale(kp[1, :25], float(scale), joints), atol=1e-6)


def test_exported_policy_acts_like_the_trained_one(runs, tmp_path):
    """``export_policy``: normaliser + policy network only; the same actions, the same layout
    check as the work directory."""
    from hvla_jax import shipped

    out = str(tmp_path / "policy")
    assert shipped.export_model(runs["workdir"], out) == "policy"
    cfg, params, layout, step = ppo.load_policy(runs["workdir"])
    cfg2, params2, layout2, step2 = ppo.load_policy(out, expected_layout=layout)
    assert step2 == step == 2 * STEPS and layout2 == layout and cfg2 == cfg
    assert _leaves_equal(params[1], params2[1]) and _leaves_equal(params[0].mean, params2[0].mean)
    obs = {k: jnp.linspace(-1, 1, n) for k, n in layout["observation_size"].items()}
    a = ppo.make_policy_fn(cfg.ppo, layout, params)(obs, jax.random.PRNGKey(0))[0]
    b = ppo.make_policy_fn(cfg.ppo, layout, params2)(obs, jax.random.PRNGKey(0))[0]
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    other = dict(layout, action_scale=0.9)
    with pytest.raises(CheckpointError, match="action_scale"):
        ppo.load_policy(out, expected_layout=other)
    with pytest.raises(CheckpointError, match="an export of step"):
        ppo.load_policy(out, step=STEPS)


def test_evaluating_an_export_writes_nothing_in_its_folder(runs, tmp_path, monkeypatch):
    """An exported (e.g. shipped, installed read-only) controller keeps its folder as it is:
    the retargeted reference clips are cached in the user's cache directory instead."""
    import glob

    from hvla_jax import shipped

    out = str(tmp_path / "policy")
    shipped.export_model(runs["workdir"], out)
    before = sorted(glob.glob(os.path.join(out, "**"), recursive=True))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    cache = tmp_path / "cache" / "hvla_jax" / "references"
    cache.mkdir(parents=True)
    for f in glob.glob(os.path.join(runs["workdir"], "references", "*.npz")):
        shutil.copy(f, cache)  # the same motions: read from the user's cache, not retargeted
    env, _, _ = evaluate.load_for_eval(out)
    assert env.references.num_clips > 0
    assert sorted(glob.glob(os.path.join(out, "**"), recursive=True)) == before


def test_streaming_tracker_steps_as_frames_arrive_and_matches_the_whole_rollout(runs):
    """Frames fed in chunks: the controller runs only as far as its lookahead has frames,
    and the finished rollout is the CPU MuJoCo rollout of the whole reference."""
    from hvla_jax.control.streaming import StreamingTracker

    motion = walking_qpos(24, speed=0.25)  # 20 fps, 1.15 s
    whole = refs.make_reference_set([motion], fps=20.0)
    env, policy, _ = evaluate.load_for_eval(runs["workdir"], references=whole)
    expected = evaluate.rollout_mujoco(env, policy, seed=3)
    tracker = StreamingTracker(env, policy, max_frames=30, fps=20.0, seed=3)
    cuts = ((0, 1), (1, 8), (8, 15), (15, 24))
    steps = [tracker.extend(motion[lo:hi]) for lo, hi in cuts]
    lookahead = max(env._config.lookahead)
    # as many steps as have their lookahead frames: N control frames so far - the lookahead
    want = [max(0, len(refs.resample_qpos(motion[:hi], 20.0, 0.02)) - lookahead) if hi > 1 else 0
            for _, hi in cuts]  # fmt: skip
    assert steps == want and steps[1] > 0 and steps[-1] < int(whole.lengths[0]) - 1
    got = tracker.finish()
    n = int(whole.lengths[0])
    assert got["qpos"].shape == (1, n, g1.NQ) and int(got["lengths"][0]) == n
    np.testing.assert_allclose(got["qpos"], expected["qpos"], atol=1e-5)
    for k in ("fall", "lost", "nan"):
        np.testing.assert_array_equal(got[k], expected[k])
    assert tracker.times["first_step_s"] > 0 and tracker.references.max_length == n
    with pytest.raises(ValueError, match="max_frames"):
        tracker.extend(np.zeros((40, g1.NQ)))
    tracker.restart(seed=3)  # the same tracker, a new stream: nothing of the last one is left
    with pytest.raises(ValueError, match="no reference yet"):
        tracker.references  # noqa: B018
    tracker.extend(motion)
    np.testing.assert_allclose(tracker.finish()["qpos"], expected["qpos"], atol=1e-5)
    # A bad chunk is refused, named with its place in the stream, and leaves nothing behind.
    tracker.restart(seed=3)
    tracker.extend(motion[:8])
    bad = motion[8:16].copy()
    bad[5, 12] = np.nan
    with pytest.raises(ValueError, match=r"qpos_chunk \(motion frames 8\.\.15\).*frame 5"):
        tracker.extend(bad)
    tracker.extend(motion[8:])
    np.testing.assert_allclose(tracker.finish()["qpos"], expected["qpos"], atol=1e-5)
    # Two frames at 100 fps are one control frame: no step to take, a clear error.
    short = StreamingTracker(env, policy, max_frames=30, fps=100.0)
    short.extend(motion[:2])
    with pytest.raises(ValueError, match="1 control frame.*at least 2"):
        short.finish()


def test_initial_policy_is_the_zero_action_with_the_asked_std(runs):
    """policy_mean_init_scale=0 and init_noise_std: Brax's tanh-normal policy starts at the
    zero action with that exploration std in every state."""
    layout = ppo.read_layout(runs["workdir"])
    p = dataclasses.replace(tiny_config().ppo, policy_mean_init_scale=0.0, init_noise_std=0.3)
    norm, policy, _ = ppo.initial_params(p, layout)
    net = ppo.make_networks(p, layout)
    obs = {k: jax.random.normal(jax.random.PRNGKey(i), (4, n))
           for i, (k, n) in enumerate(layout["observation_size"].items())}  # fmt: skip
    out = net.policy_network.apply(norm, policy, obs)
    mean, scale = np.split(np.asarray(out), 2, axis=-1)
    np.testing.assert_allclose(mean, 0.0, atol=1e-6)
    np.testing.assert_allclose(np.log1p(np.exp(scale)) + 0.001, 0.3, atol=0.02)
    brax_default = ppo.init_params(tiny_config().ppo, layout)[1]
    assert _leaves_equal(ppo.initial_params(tiny_config().ppo, layout)[1], brax_default)


def test_controllers_from_before_residual_actions_are_read_as_standing_pose_ones(runs, tmp_path):
    """config.json / observation_layout.json without env.action_mode predate it: their
    actions were around the standing pose; a residual env refuses such a policy."""
    old = str(tmp_path / "old")
    shutil.copytree(runs["workdir"], old)
    for name in ("config.json", ppo.LAYOUT_FILE):
        path = os.path.join(old, name)
        with open(path) as f:
            d = json.load(f)
        (d["env"] if name == "config.json" else d).pop("action_mode")
        with open(path, "w") as f:
            json.dump(d, f)
    assert ppo.read_config(old).env.action_mode == "default"
    layout = ppo.read_layout(runs["workdir"])
    with pytest.raises(CheckpointError, match="action_mode: checkpoint 'default'"):
        ppo.check_layout(ppo.read_layout(old), layout, old)


def test_controllers_from_before_effort_scales_keep_their_settings(runs, tmp_path):
    """A run that predates env.action_scale_mode / env.linvel_obs had uniform scales and no
    linear velocity: it is read so and resumes only with those settings; the layout check
    names either difference."""
    from hvla_jax.checkpoint import Checkpointer

    old = str(tmp_path / "old")
    shutil.copytree(runs["workdir"], old)
    path = os.path.join(old, "config.json")
    with open(path) as f:
        d = json.load(f)
    for k in ("action_scale_mode", "linvel_obs"):
        d["env"].pop(k)
    with open(path, "w") as f:
        json.dump(d, f)
    cfg = ppo.read_config(old)
    assert (cfg.env.action_scale_mode, cfg.env.linvel_obs) == ("uniform", False)
    assert isinstance(ppo._checkpointer(cfg, old), Checkpointer)  # resumes as it was
    with pytest.raises(CheckpointError, match="env.linvel_obs"):
        ppo._checkpointer(tiny_config(), old)
    diffs = ppo.layout_diff(ppo.observation_layout(cfg), ppo.observation_layout(tiny_config()))
    assert "state_segments differ" in diffs
    effort = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, action_scale_mode="effort"))
    diffs = ppo.layout_diff(ppo.observation_layout(cfg), ppo.observation_layout(effort))
    assert diffs == ["action_scale_mode: checkpoint 'uniform', this env 'effort'"]


# full suite only: the StreamingTracker test below covers the controller side of streaming
@pytest.mark.slow
def test_hvla_run_streams_into_the_controller(runs, tmp_path):
    """``hvla run --stream`` (the shipped language model and tokenizer, this controller):
    the report's physics comes from the stream; what --stream cannot do is refused."""
    from hvla_jax.cli import main

    out = str(tmp_path / "stream")
    assert main(["run", "a person waves", "--controller", runs["workdir"], "--stream",
                 "--time", "1s", "--no-video", "--out", out]) == 0  # fmt: skip
    with open(os.path.join(out, "report.json")) as f:
        rep = json.load(f)
    assert rep["tracking"]["streamed"] is True and rep["motion"]["frames"] == 20
    t = rep["timings_s"]
    # on the request's clock (stream_total_s alone runs from the stream's start: comparing it
    # with the request-clock times failed once loading took longer than the stream's tail)
    assert 0 < t["stream_start_s"] <= t["first_motion_frame_s"] <= t["first_physics_step_s"]
    assert t["first_physics_step_s"] <= t["stream_start_s"] + t["stream_total_s"]
    assert rep["retarget"]["frames"] == 20 and np.isfinite(rep["tracking"]["mpjpe_mm"])
    for extra in (["--no-physics"], ["--sim", "mjx", "--controller", runs["workdir"]]):
        assert main(["run", "a person waves", "--stream", "--time", "1s", "--no-video",
                     "--out", out, *extra]) == 2  # fmt: skip


def test_references_command_retargets_once_into_the_cache_that_train_reads(
    tmp_path, monkeypatch, capsys
):
    """``hvla controller references`` writes WORKDIR/references/references_<key>.npz (the
    file ``train`` with the same config reads) and, run again, reads it instead of retargeting.
    The retargeting itself is replaced here (it has its own tests)."""
    from hvla_jax.cli import main

    solved = []

    def fake_retarget(chosen, m, print_fn):
        solved.append(len(chosen))
        n = len(chosen)
        return {"qpos": np.stack([walking_qpos(m.max_frames)] * n).astype(np.float32),
                "lengths": np.full(n, m.max_frames, np.int32),
                "ids": np.array([i for i, _ in chosen], np.int64),
                "error_mm": np.zeros(n, np.float32)}  # fmt: skip

    monkeypatch.setattr(ppo, "_retarget_split", fake_retarget)
    config = os.path.join(os.path.dirname(__file__), "..", "experiments", "controller_ci_tiny.py")
    workdir = str(tmp_path / "w")
    argv = ["controller", "references", "--config", config, "--workdir", workdir]
    assert main(argv) == 0
    out = capsys.readouterr().out
    path = ppo.reference_cache_path(tiny_config().motions, workdir)
    assert os.path.exists(path) and f"cached: {path} (8 train clips, 2 held-out clips)" in out
    assert solved == [8, 2]  # max_train_clips, max_eval_clips
    assert main(argv) == 0
    assert f"already cached: {path}" in capsys.readouterr().out and solved == [8, 2]
    # the batch size only groups the clips: the same cache; another motion setting is another
    assert main(argv + ["--set", "motions.retarget_batch=256"]) == 0
    assert f"already cached: {path}" in capsys.readouterr().out and solved == [8, 2]
    assert main(argv + ["--set", "motions.max_train_clips=4"]) == 0
    assert solved == [8, 2, 4, 2]


# --------------------------------------------------------------------------------------------
# Failure-weighted clip sampling (ppo.adaptive_clip_mix)


def test_reset_draws_clips_by_their_weights(clips):
    train = clips[0]  # 3 clips
    env = ppo.make_env(tiny_config().env, train, clip_weights=np.array([1.0, 0.0, 3.0]))
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 400))
    drawn = np.asarray(states.info["clip"])
    assert not (drawn == 1).any()  # weight 0: never
    assert abs((drawn == 2).mean() - 0.75) < 0.07  # 3 of 4
    for bad in (np.ones(2), np.zeros(3), np.array([1.0, -1.0, 1.0]), np.array([1.0, np.nan, 1.0])):
        with pytest.raises(ValueError, match="clip_weights: expected 3"):
            ppo.make_env(tiny_config().env, train, clip_weights=bad)


def test_adaptive_clip_weights_mix_uniform_and_shortfall():
    w = ppo.adaptive_clip_weights(np.array([0.0, 0.5, 1.0]), 0.5)
    np.testing.assert_allclose(w, 0.5 / 3 + 0.5 * np.array([0.0, 1 / 3, 2 / 3]))
    np.testing.assert_allclose(ppo.adaptive_clip_weights(np.zeros(4), 0.8), 0.25)
    with pytest.raises(ValueError, match=r"ppo.adaptive_clip_mix: expected a share in \[0, 1\]"):
        ppo._check_ppo(tiny_config(adaptive_clip_mix=1.5).ppo)


def test_clip_shortfall_is_the_untracked_share_of_each_clip(runs, clips, evaluation):
    """clip_shortfall rolls the policy out as `hvla controller eval` does: 1 - the frames it
    tracks before the first termination over the clip's length, clip by clip."""
    cfg, params, layout, _ = ppo.load_policy(runs["workdir"])
    got = ppo.clip_shortfall(cfg.env, cfg.ppo, layout, params, clips[1], seed=0)
    r = evaluation[3]["rollouts"]["mjx"]
    lengths = np.asarray(r["lengths"])
    in_clip = np.arange(r["fall"].shape[1])[None] < lengths[:, None]
    failed = (r["fall"] | r["lost"] | r["nan"]) & in_clip
    ever = np.cumsum(failed, 1) > 0
    want = 1 - (in_clip & ~ever).sum(1) / lengths
    np.testing.assert_allclose(got, want)
    assert ((got >= 0) & (got <= 1)).all()


def test_clip_weights_are_kept_between_calls_until_the_interval(tmp_path, clips, monkeypatch):
    computed = []

    def fake_shortfall(env_cfg, p, layout, params, references, *, seed=0):
        computed.append(references.num_clips)
        return np.array([0.0, 1.0, 0.0])

    monkeypatch.setattr(ppo, "clip_shortfall", fake_shortfall)
    cfg = tiny_config(adaptive_clip_mix=0.6, adaptive_clip_interval=1000)
    train, w = clips[0], str(tmp_path)
    say = []

    def weights(done, c=cfg):
        return ppo._clip_weights_for_run(c, w, {}, "params", done, train, say.append)

    assert weights(0) is None  # a fresh run has no policy to weigh the clips with
    first = weights(500)
    np.testing.assert_allclose(first, [0.4 / 3, 0.4 / 3 + 0.6, 0.4 / 3])
    np.testing.assert_allclose(weights(1400), first)  # 900 steps later: the saved weights
    assert computed == [3]
    assert "loses 1 of 3 training clips" in say[0] and "env step 500" in say[1]
    weights(1500)  # 1,000 steps after they were computed: again
    assert computed == [3, 3]
    with open(os.path.join(w, ppo.CLIP_WEIGHTS_FILE)) as f:
        assert json.load(f)["env_steps"] == 1500
    weights(1600, dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, adaptive_clip_mix=0.3)))
    assert computed == [3, 3, 3]  # another mix: recomputed
    off = dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, adaptive_clip_mix=0.0))
    assert weights(1700, off) is None
