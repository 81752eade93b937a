"""Train the G1 tracking controller with Brax's PPO and Playground's training wrappers.

    from hvla_jax.control import ppo
    cfg = ppo.ControllerConfig()                       # or an experiments/controller_*.py file
    result = ppo.train_controller(cfg, "runs/controller")   # references: synthetic, cached
    policy, layout = ppo.load_policy("runs/controller", expected_layout=...)

* Training is ``brax.training.agents.ppo.train`` on :class:`TrackingEnv` wrapped by
  ``mujoco_playground.wrapper.wrap_for_brax_training(full_reset=True)`` (``wrap_env_fn``), with
  the env's :func:`domain_randomize` as ``randomization_fn`` and Brax's ``make_ppo_networks``
  (policy on ``state``, critic on ``privileged_state``, as Playground's G1 config). The full
  reset matters: Playground's default auto-reset restores only the cached first state's data and
  observation and keeps the env info (clip, start frame, step), so a finished episode would
  restart at its old clip and frame forever and every env would replay one (clip, start) pair;
  with ``full_reset`` each finished episode draws a new clip and start frame. Brax's own
  evaluator runs on the held-out reference clips, in the evaluation env (no observation noise,
  pushes or initial noise; Brax still applies the domain randomisation and starts each episode
  at a random frame), so ``eval/episode_reward`` is a held-out figure but not the
  ``hvla controller eval`` one, which tracks each clip from its first frame.
* Progress leaves through one ``progress_fn(step, metrics)`` (console + TensorBoard by default,
  :func:`hvla_jax.progress.make_progress_fn`), with ``step`` counted over all runs.
* Checkpoints: orbax (:class:`hvla_jax.checkpoint.Checkpointer`), written from Brax's
  ``policy_params_fn`` callback after every training epoch under ``workdir/checkpoints/<step>``
  with the env steps done and the observation layout. A later run in the same ``workdir``
  restores the latest one through Brax's ``restore_params`` and trains the remaining steps, so
  a killed run continues from its last checkpoint. Brax 0.14.2's own ``save_checkpoint_path`` /
  ``restore_checkpoint_path`` are not used: they restart the step count at 0 on every run (the
  step folders of two runs collide) and, like ``restore_params``, save and restore only
  (normalizer, policy, value); nothing in Brax 0.14.2's PPO accepts an optimizer state. So
  each checkpoint also holds Brax's optimizer state (Adam's step count and moments, read off
  the TrainingState that Brax's ``_strip_weak_type`` sees after each epoch), and a resumed run
  swaps it into the TrainingState that the first epoch trains from (:class:`_OptimizerHook`):
  Adam continues as in one uninterrupted run. A checkpoint from before this resumes with a
  fresh Adam (a printed note says so).
* The observation layout (sizes and the env config that fixes them) is saved beside the policy
  (``workdir/observation_layout.json`` and in every checkpoint); :func:`load_policy` refuses a
  checkpoint whose layout differs from the env it is asked to drive (CheckpointError naming the
  file and the fields).
* Reference motions: synthetic clips (or a dataset folder), retargeted once and cached as an
  ``.npz`` (:func:`load_references`); the ``train`` split trains, the ``test`` split evaluates.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import json
import os
import re
import time
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from ml_collections import config_dict
from mujoco_playground import wrapper as pg_wrapper

from hvla_jax.control import envs
from hvla_jax.control import references as refs
from hvla_jax.control import tracking_env as te
from hvla_jax.errors import CheckpointError, MotionDataError
from hvla_jax.robot import g1

LAYOUT_FILE = "observation_layout.json"
LAYOUT_VERSION = 1
ENV_NAME = "G1Tracking"


# --------------------------------------------------------------------------------------------
# Config


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """The tracking env's settings that an experiment chooses (the rest: env defaults)."""

    ctrl_dt: float = 0.02
    sim_dt: float = 0.004
    action_scale: float = 0.25
    # "reference": PD targets = reference joint angles + action_scale * action (residual);
    # "default": the standing pose + action_scale * action (Playground's G1 tasks, scale 0.5).
    action_mode: str = "reference"
    # "uniform": action_scale rad for every joint; "effort": action_scale * the joint's torque
    # limit / its kp (BeyondMimic's rule: the ankles get 2.5 times the uniform authority, the
    # kp-2 ankle-roll and wrist joints their whole range)
    action_scale_mode: str = "uniform"
    # the pelvis linear velocity (odometry) in the policy's observation
    linvel_obs: bool = True
    lookahead: tuple = (1, 2, 5, 10)
    noise_level: float = 1.0  # observation noise (0: none)
    push: bool = True
    # seconds between pushes, drawn per episode (runs made before this field: 5-10 s, which
    # episodes of these clips' length never reached)
    push_interval: tuple = (1.0, 3.0)
    # noiseless proprioception in the critic's privileged_state (runs made before: none)
    critic_clean_proprio: bool = True
    domain_randomization: bool = True
    min_pelvis_height: float = 0.3
    max_keypoint_error: float = 0.3


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Brax PPO hyper-parameters (names as ``brax.training.agents.ppo.train``'s arguments)."""

    num_timesteps: int = 200_000_000
    num_evals: int = 20
    episode_length: int = 1000
    num_envs: int = 8192
    batch_size: int = 256
    num_minibatches: int = 32
    unroll_length: int = 20
    num_updates_per_batch: int = 4
    learning_rate: float = 3e-4
    entropy_cost: float = 0.005
    discounting: float = 0.97
    gae_lambda: float = 0.95
    clipping_epsilon: float = 0.2
    max_grad_norm: float = 1.0
    reward_scaling: float = 1.0
    normalize_observations: bool = True
    num_resets_per_eval: int = 1
    num_eval_envs: int = 128
    deterministic_eval: bool = True
    run_evals: bool = True
    # Brax's training-rollout episode statistics (episode/length, episode/sum_reward and each
    # env metric, over the last 100 episodes that ended) through progress_fn, at most once per
    # training_metrics_steps env steps (0: once per epoch): a learning curve where
    # ppo.run_evals=false leaves only the losses. The cost: a host callback per training step,
    # and jax keeps no program with a host callback in its persistent compilation cache, so a
    # resumed call on a warm machine compiles the epoch again (~2 minutes on an H200).
    log_training_metrics: bool = False
    training_metrics_steps: int = 0
    # Failure-weighted clip sampling (BeyondMimic's adaptive sampling, per clip): a share
    # adaptive_clip_mix of the training resets draws clips in proportion to how much of each
    # the current policy loses (1 - the fraction of its frames tracked from frame 0, in the
    # evaluation env), the rest uniformly; 0 samples uniformly. The weights come from the
    # checkpoint a call resumes from and are kept in <workdir>/clip_weights.json until the run
    # has trained adaptive_clip_interval more env steps, so calls in between compile the same
    # epoch program (the weights are a constant in it) and a warm machine's cache serves it.
    adaptive_clip_mix: float = 0.0
    adaptive_clip_interval: int = 50_000_000
    policy_hidden_layer_sizes: tuple = (512, 256, 128)
    value_hidden_layer_sizes: tuple = (512, 256, 128)
    policy_obs_key: str = "state"
    value_obs_key: str = "privileged_state"
    # The first policy (:func:`initial_params`; None: Brax's own initialisation): the scale of
    # its action mean (its last layer's mean half times this; 0 starts from the zero action,
    # with env.action_mode "reference" PD tracking of the reference) and its exploration std
    # (before the tanh), the same in every state at the start.
    policy_mean_init_scale: float | None = None
    init_noise_std: float | None = None
    seed: int = 0
    # GPUs (local devices) to spread the environments over (Brax pmaps the epoch over them;
    # num_envs must split evenly); 0: every local device.
    max_devices_per_host: int = 0


# RetargetConfig.foot_slide when motions.retarget_foot_slide was added: what every reference
# cache and run made before it was solved with (a test checks they still agree). Fixed here,
# not read from RetargetConfig, so a new retargeting default cannot relabel old caches.
LEGACY_FOOT_SLIDE = 1e-3


@dataclasses.dataclass(frozen=True)
class MotionConfig:
    """Where the reference motions come from and how they are retargeted.

    source: "synthetic" (data_pipelines.synthetic, clips 0..num_clips-1 of dataset ``seed``) or
      a dataset folder (data_pipelines.dataset.MotionDataset).
    max_frames: clips are cropped to this many frames (at ``fps``) and padded to it, so the
      retargeter compiles one shape. min_frames: shorter clips are skipped.
    max_train_clips / max_eval_clips: the first that many clips of each split (0: all).
    retarget_*: retargeting effort (hvla_jax.robot.retarget.RetargetConfig fields), and
      ``retarget_foot_slide``, the weight of its planted-ankle slide term: 0.03 instead of the
      default 1e-3 takes the held-out clips' slide from 2.6 to 0.8 cm/s for 3.3 mm more mean
      keypoint error, 11 mm on the squat clips (experiments/retarget_foot_slide_sweep.py,
      RESULTS.md).
    cache_dir: where the retargeted clips are cached ("" = <workdir>/references).
    """

    source: str = "synthetic"
    num_clips: int = 500
    seed: int = 0
    fps: float = 20.0
    split_key: str = "split_random"
    train_split: str = "train"
    eval_split: str = "test"
    max_frames: int = 200
    min_frames: int = 30
    max_train_clips: int = 0
    max_eval_clips: int = 32
    retarget_batch: int = 16
    retarget_first_frame_steps: int = 300
    retarget_frame_steps: int = 60
    retarget_clip_steps: int = 300
    retarget_foot_slide: float = LEGACY_FOOT_SLIDE
    cache_dir: str = ""


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    env: EnvConfig = EnvConfig()
    ppo: PPOConfig = PPOConfig()
    motions: MotionConfig = MotionConfig()


# What must agree to resume in a work directory (the rest, e.g. num_timesteps, may change):
# the env, the networks, the seed (the domain randomisation is drawn from it) and every motion
# setting that decides the training clips. The eval split (max_eval_clips, eval_split) may
# change (Brax's evaluator only), as may where the clips are cached and the retargeting batch
# (the same clips, in other chunks). Every field here was in config.json from the first
# version on (but motions.retarget_foot_slide, which a run made before it was added was solved
# with at LEGACY_FOOT_SLIDE, _checkpointer's default), so runs made before these were added
# resume as before.
MUST_MATCH = (
    "env",
    "ppo.policy_hidden_layer_sizes",
    "ppo.value_hidden_layer_sizes",
    "ppo.policy_obs_key",
    "ppo.value_obs_key",
    "ppo.normalize_observations",
    "ppo.seed",
    "motions.source",
    "motions.num_clips",
    "motions.seed",
    "motions.fps",
    "motions.split_key",
    "motions.train_split",
    "motions.max_frames",
    "motions.min_frames",
    "motions.max_train_clips",
    "motions.retarget_first_frame_steps",
    "motions.retarget_frame_steps",
    "motions.retarget_clip_steps",
    "motions.retarget_foot_slide",
)


def to_dict(cfg: ControllerConfig) -> dict[str, Any]:
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def as_config(cfg_or_dict: ControllerConfig | Mapping[str, Any]) -> ControllerConfig:
    """A ControllerConfig from itself or from a (nested) dict; unknown keys are a ValueError."""
    if isinstance(cfg_or_dict, ControllerConfig):
        return cfg_or_dict
    from hvla_jax.config import from_dict

    return from_dict(ControllerConfig, dict(cfg_or_dict))


# What a run made before these env fields existed was trained with.
LEGACY_ENV = {"action_scale_mode": "uniform", "linvel_obs": False, "push_interval": [5.0, 10.0],
              "critic_clean_proprio": False}  # fmt: skip


def read_config(workdir: str) -> ControllerConfig:
    """The ControllerConfig a work (or exported) directory was trained with (its config.json).
    A config written before ``env.action_mode`` existed was around the standing pose; one
    written before ``env.action_scale_mode``, ``env.linvel_obs``, ``env.push_interval`` or
    ``env.critic_clean_proprio`` existed had :data:`LEGACY_ENV`."""
    from hvla_jax.checkpoint import load_config_json

    d = load_config_json(workdir)
    if isinstance(d.get("env"), dict):
        d = {**d, "env": {"action_mode": "default", **LEGACY_ENV, **d["env"]}}
    return as_config(d)


def load_config_file(path: str) -> ControllerConfig:
    """Run an experiment file's ``get_config()`` (experiments/controller_*.py)."""
    from hvla_jax.config import load_config_file as _load

    return _load(path, ControllerConfig)


def env_config(cfg: EnvConfig, **overrides: Any) -> config_dict.ConfigDict:
    """The tracking env's ConfigDict for ``cfg`` (keyword overrides win, dotted names allowed)."""
    c = te.default_config()
    c.ctrl_dt = float(cfg.ctrl_dt)
    c.sim_dt = float(cfg.sim_dt)
    c.action_scale = float(cfg.action_scale)
    c.action_mode = str(cfg.action_mode)
    c.action_scale_mode = str(cfg.action_scale_mode)
    c.linvel_obs = bool(cfg.linvel_obs)
    c.lookahead = tuple(int(k) for k in cfg.lookahead)
    c.noise_config.level = float(cfg.noise_level)
    c.push_config.enable = bool(cfg.push)
    lo, hi = (float(x) for x in cfg.push_interval)
    if not 0 < lo <= hi:
        raise ValueError(f"env.push_interval {tuple(cfg.push_interval)}: expected (min, max) "
                         "seconds with 0 < min <= max")  # fmt: skip
    c.push_config.interval_range = [lo, hi]
    c.privileged_clean_proprio = bool(cfg.critic_clean_proprio)
    c.termination.min_pelvis_height = float(cfg.min_pelvis_height)
    c.termination.max_keypoint_error = float(cfg.max_keypoint_error)
    for k, v in overrides.items():
        node = c
        *parents, leaf = k.split(".")
        for p in parents:
            node = node[p]
        node[leaf] = v
    return c


def eval_env_config(cfg: EnvConfig) -> config_dict.ConfigDict:
    """The env config for measuring tracking: no observation noise, no pushes, no init noise."""
    return env_config(
        cfg,
        **{"noise_config.level": 0.0, "push_config.enable": False,
           "init_noise.joint_pos": 0.0, "init_noise.joint_vel": 0.0},
    )  # fmt: skip


def wrap_for_training(
    env, episode_length: int = 1000, action_repeat: int = 1, randomization_fn=None,
    *, episode_stats: bool = False,
):  # fmt: skip
    """Playground's Brax training wrappers with full resets (Brax's ``wrap_env_fn``).

    The tracking env keeps its episode's clip, start frame and step count in ``info``; the
    default auto-reset (``full_reset=False``) restores only the cached first state's data and
    observation, so after its first episode an env would be scored against the wrong frames.

    A full reset also replaces ``info["episode_done"]`` and ``info["episode_metrics"]`` (Brax's
    ``EpisodeWrapper`` keeps them there) with the fresh episode's zeros, so Brax's training
    metrics logger (``ppo.log_training_metrics``) would never see an episode end. With
    ``episode_stats`` the two pass the reset through the auto-reset's preserved-info key, as
    Brax's own auto-reset leaves them: the ended episode's figures for one step, then zeroed by
    ``EpisodeWrapper`` as usual. (The same wrappers as Playground's ``wrap_for_brax_training``
    otherwise.)
    """
    from brax.envs.wrappers import training as brax_training

    if not episode_stats:
        return pg_wrapper.wrap_for_brax_training(
            env, episode_length=episode_length, action_repeat=action_repeat,
            randomization_fn=randomization_fn, full_reset=True,
        )  # fmt: skip
    if randomization_fn is None:
        env = brax_training.VmapWrapper(env)
    else:
        env = pg_wrapper.BraxDomainRandomizationVmapWrapper(env, randomization_fn)
    env = brax_training.EpisodeWrapper(env, episode_length, action_repeat)
    env = pg_wrapper.BraxAutoResetWrapper(_SaveEpisodeStats(env), full_reset=True)
    return _EpisodeStatsThroughReset(env)


_PRESERVED = "AutoResetWrapper_preserve_info"  # Playground's full auto-reset passes it on
_EPISODE_STATS = ("episode_done", "episode_metrics")


class _SaveEpisodeStats(pg_wrapper.Wrapper):
    """Inside the auto-reset: a copy of EpisodeWrapper's episode statistics under the key that
    Playground's full reset carries over from the stepped state."""

    def _save(self, state):  # (merged into whatever else the key may carry)
        state.info[_PRESERVED] = {
            **state.info.get(_PRESERVED, {}),
            **{k: state.info[k] for k in _EPISODE_STATS},
        }
        return state

    def reset(self, rng):
        return self._save(self.env.reset(rng))

    def step(self, state, action):
        return self._save(self.env.step(state, action))


class _EpisodeStatsThroughReset(pg_wrapper.Wrapper):
    """Outside the auto-reset: the saved statistics back where Brax's unroll reads them."""

    def step(self, state, action):
        state = self.env.step(state, action)
        state.info.update({k: state.info[_PRESERVED][k] for k in _EPISODE_STATS})
        return state


def make_env(
    cfg: EnvConfig,
    references: refs.ReferenceSet,
    *,
    evaluation: bool = False,
    clip_weights: np.ndarray | None = None,
):
    config = eval_env_config(cfg) if evaluation else env_config(cfg)
    return envs.get(ENV_NAME, config=config, references=references, clip_weights=clip_weights)


CLIP_WEIGHTS_FILE = "clip_weights.json"


def clip_shortfall(env_cfg: EnvConfig, p: PPOConfig, layout, params, references, *, seed=0):
    """[num_clips] 1 - the fraction of each clip's frames the policy ``params`` tracks from
    frame 0 before its first termination, in the evaluation env (MJX): 0 for a clip it
    finishes, 1 for one it loses at once."""
    from hvla_jax.control import evaluate

    env = make_env(env_cfg, references, evaluation=True)
    r = evaluate.rollout_mjx(env, make_policy_fn(p, layout, params), seed=seed)
    return 1.0 - evaluate.tracked_frames(r) / np.asarray(r["lengths"])


def adaptive_clip_weights(shortfall: np.ndarray, mix: float) -> np.ndarray:
    """Reset probabilities: ``mix`` in proportion to ``shortfall``, the rest uniform (all
    uniform when the policy loses nothing)."""
    shortfall = np.asarray(shortfall, np.float64)
    n = len(shortfall)
    if shortfall.sum() <= 0:
        return np.full(n, 1.0 / n)
    return (1.0 - mix) / n + mix * shortfall / shortfall.sum()


def _clip_weights_for_run(cfg, workdir, layout, params, done, references, print_fn):
    """The clip weights a call trains with (None: uniform), from ``workdir/clip_weights.json``
    while it is recent enough for ``ppo.adaptive_clip_interval``, else recomputed from the
    resumed policy and written there."""
    p = cfg.ppo
    if p.adaptive_clip_mix <= 0 or params is None or done <= 0:
        return None
    path = os.path.join(workdir, CLIP_WEIGHTS_FILE)
    n = references.num_clips
    if os.path.exists(path):
        with open(path) as f:
            saved = json.load(f)
        fresh = done - int(saved["env_steps"]) < max(p.adaptive_clip_interval, 1)
        if fresh and saved.get("mix") == p.adaptive_clip_mix and len(saved["weights"]) == n:
            print_fn(f"adaptive clip sampling: the weights of env step {saved['env_steps']} "
                     f"({path})")  # fmt: skip
            return np.asarray(saved["weights"])
    t = time.time()
    shortfall = clip_shortfall(cfg.env, p, layout, params, references, seed=p.seed)
    w = adaptive_clip_weights(shortfall, p.adaptive_clip_mix)
    lost = int((shortfall > 0).sum())
    hard = np.asarray(shortfall) > 0
    print_fn(f"adaptive clip sampling: the policy of env step {done} loses {lost} of {n} training "
             f"clips ({100 * float(shortfall.mean()):.0f}% of their frames); they get "
             f"{100 * float(w[hard].sum()):.0f}% of the resets ({time.time() - t:.0f} s)")  # fmt: skip
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as f:
        json.dump({"env_steps": int(done), "mix": p.adaptive_clip_mix,
                   "shortfall": [float(x) for x in shortfall],
                   "weights": [float(x) for x in w]}, f)  # fmt: skip
    os.replace(tmp, path)
    return w


# --------------------------------------------------------------------------------------------
# Observation layout: saved beside the policy, checked on loading


def observation_layout(cfg: ControllerConfig | EnvConfig, ppo_cfg: PPOConfig | None = None):
    """What a policy's input and output mean: sizes, segments and the env settings behind them."""
    if isinstance(cfg, ControllerConfig):
        env_cfg, ppo_cfg = cfg.env, cfg.ppo
    else:
        env_cfg = cfg
    ppo_cfg = ppo_cfg or PPOConfig()
    c = env_config(env_cfg)
    sizes = te.observation_sizes(c)
    nj = g1.NU
    future = [
        [f"ref+{k}/{name}", n]
        for k in c.lookahead
        for name, n in (("keypoints", 45), ("root_pos", 3), ("root_rot6", 6), ("joint_pos", nj))
    ]
    segments = [["joint_pos", nj], ["joint_vel", nj], ["gravity", 3], ["gyro", 3]]
    segments += [["linvel", 3]] if c.linvel_obs else []
    segments += [["last_action", nj]] + future
    return {
        "version": LAYOUT_VERSION,
        "env": ENV_NAME,
        "observation_size": dict(sizes),
        "action_size": g1.NU,
        "policy_obs_key": ppo_cfg.policy_obs_key,
        "value_obs_key": ppo_cfg.value_obs_key,
        "state_segments": segments,
        "joint_names": list(g1.JOINT_NAMES),
        "ctrl_dt": float(c.ctrl_dt),
        "sim_dt": float(c.sim_dt),
        "action_scale": float(c.action_scale),
        "action_mode": str(c.action_mode),
        "action_scale_mode": str(c.action_scale_mode),
        "lookahead": [int(k) for k in c.lookahead],
        "policy_hidden_layer_sizes": [int(n) for n in ppo_cfg.policy_hidden_layer_sizes],
        "value_hidden_layer_sizes": [int(n) for n in ppo_cfg.value_hidden_layer_sizes],
        "normalize_observations": bool(ppo_cfg.normalize_observations),
    }


# Differences in these make a policy meaningless for an env (the rest is reported too).
_LAYOUT_KEYS = (
    "version", "env", "observation_size", "action_size", "policy_obs_key", "value_obs_key",
    "state_segments", "joint_names", "ctrl_dt", "action_scale", "action_mode",
    "action_scale_mode", "lookahead",
    "policy_hidden_layer_sizes", "value_hidden_layer_sizes", "normalize_observations",
)  # fmt: skip


def layout_diff(saved: Mapping[str, Any], expected: Mapping[str, Any]) -> list[str]:
    # Layouts written before actions could be residuals around the reference were around the
    # standing pose.
    saved = {"action_mode": "default", "action_scale_mode": "uniform", **saved}
    out = []
    for k in _LAYOUT_KEYS:
        a, b = saved.get(k), expected.get(k)
        if json.loads(json.dumps(a)) != json.loads(json.dumps(b)):
            if k in ("state_segments", "joint_names"):
                out.append(f"{k} differ")
            else:
                out.append(f"{k}: checkpoint {a!r}, this env {b!r}")
    return out


def check_layout(saved: Mapping[str, Any], expected: Mapping[str, Any], path: str) -> None:
    diffs = layout_diff(saved, expected)
    if diffs:
        raise CheckpointError(
            "the policy was trained with another observation layout: " + "; ".join(diffs)
            + " (evaluate it with the env config it was trained with)",
            path=path,
        )  # fmt: skip


def read_layout(workdir: str) -> dict[str, Any]:
    """The observation layout saved beside a policy; a layout that predates
    ``action_scale_mode`` (it has ``action_mode``) was written with uniform scales."""
    path = os.path.join(workdir, LAYOUT_FILE)
    try:
        with open(path) as f:
            layout = json.load(f)
        if isinstance(layout, dict) and "action_mode" in layout:
            layout = {"action_scale_mode": "uniform", **layout}
        return layout
    except FileNotFoundError:
        raise CheckpointError(
            "no observation layout: not a controller work directory", path=workdir
        ) from None
    except json.JSONDecodeError as e:
        raise CheckpointError(f"not valid JSON: {e}", path=path) from None


# --------------------------------------------------------------------------------------------
# Reference motions (retargeted once, cached)


def _motion_key(m: MotionConfig) -> str:
    """The reference cache's key: every motion setting that changes the retargeted clips
    (not where the cache lives, nor ``retarget_batch``, which only groups clips padded to
    one shape: `hvla controller references` with the default batch then serves a GPU run
    that retargets 256 at a time; on the CPU, controller_default.py's 448 clips came out
    bit-identical in batches of 16 and of 256, 2026-12-24)."""
    d = dataclasses.asdict(m)
    d.pop("cache_dir")
    d.pop("retarget_batch")
    if d["retarget_foot_slide"] == LEGACY_FOOT_SLIDE:
        # the caches made before the field existed were solved with the default: same key
        d.pop("retarget_foot_slide")
    return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:12]


def _source_clips(m: MotionConfig) -> dict[str, list[tuple[int, np.ndarray]]]:
    """{split: [(clip index, joints [T, 15, 3])]} for the train and eval splits."""
    out: dict[str, list[tuple[int, np.ndarray]]] = {m.train_split: [], m.eval_split: []}
    if m.source == "synthetic":
        from data_pipelines.synthetic import generate_clips

        for clip in generate_clips(m.num_clips, m.seed, m.fps):
            split = clip.meta[m.split_key]
            if split in out:
                out[split].append((int(clip.meta["index"]), np.asarray(clip.joints)))
        return out
    from data_pipelines.dataset import MotionDataset

    ds = MotionDataset(m.source)
    for split in out:
        for i in ds.indices(split, m.split_key)[: m.num_clips]:
            clip = ds[i]
            if abs(float(clip.fps) - m.fps) > 1e-6:
                raise ValueError(
                    f"motions.fps: {m.fps} but {m.source} clip {i} is at {clip.fps} fps"
                )
            out[split].append((int(i), np.asarray(clip.joints)))
    return out


def retarget_config(m: MotionConfig):
    """The RetargetConfig a motion config's clips are solved with (its ``retarget_*``)."""
    from hvla_jax.robot import retarget as rt

    return rt.RetargetConfig(
        first_frame_steps=m.retarget_first_frame_steps,
        frame_steps=m.retarget_frame_steps,
        clip_steps=m.retarget_clip_steps,
        foot_slide=m.retarget_foot_slide,
    )


def _retarget_split(
    clips: list[tuple[int, np.ndarray]], m: MotionConfig, print_fn
) -> dict[str, np.ndarray]:
    from hvla_jax.robot import retarget as rt

    config = retarget_config(m)
    keep = [(i, j[: m.max_frames]) for i, j in clips if len(j) >= m.min_frames]
    if not keep:
        return {
            "qpos": np.zeros((0, m.max_frames, g1.NQ), np.float32),
            "lengths": np.zeros(0, np.int32),
            "ids": np.zeros(0, np.int64),
            "error_mm": np.zeros(0, np.float32),
        }
    qpos, lengths, errors = [], [], []
    B = m.retarget_batch
    for lo in range(0, len(keep), B):
        chunk = [j for _, j in keep[lo : lo + B]]
        n = len(chunk)
        chunk = chunk + [chunk[-1]] * (B - n)  # one batch shape: one compile
        joints, lens = rt.pad_clips(chunk, m.max_frames)
        t = time.time()
        res = jax.device_get(rt.retarget_batch(joints, lens, m.fps, config))
        dt = time.time() - t
        print_fn(f"retargeted clips {lo}..{lo + n - 1} of {len(keep)} in {dt:.2f} s "
                 f"({B * m.max_frames / dt:,.0f} padded frames/s)")  # fmt: skip
        qpos.append(np.asarray(res.qpos[:n], np.float32))
        lengths.append(lens[:n])
        mask = np.asarray(res.mask[:n], bool)
        errors.append((np.asarray(res.error_mm[:n]) * mask).sum(-1) / mask.sum(-1))
    return {
        "qpos": np.concatenate(qpos),
        "lengths": np.concatenate(lengths).astype(np.int32),
        "ids": np.array([i for i, _ in keep], np.int64),
        "error_mm": np.concatenate(errors).astype(np.float32),
    }


def reference_cache_path(m: MotionConfig, workdir: str | None) -> str:
    base = m.cache_dir or os.path.join(workdir or ".", "references")
    return os.path.join(base, f"references_{_motion_key(m)}.npz")


def load_references(
    m: MotionConfig,
    *,
    workdir: str | None = None,
    dt: float = 0.02,
    min_frames: int = 12,
    print_fn: Callable[[str], None] = print,
) -> dict[str, refs.ReferenceSet]:
    """{"train": ReferenceSet, "eval": ReferenceSet} for the motion config.

    The retargeted G1 clips are cached in :func:`reference_cache_path` (keyed by the motion
    settings) and reused by every later run; retargeting compiles once per padded shape
    (~40 s on a 2-core CPU), so the first run pays it once.
    """
    path = reference_cache_path(m, workdir)
    if os.path.exists(path):
        with np.load(path) as z:
            data = {k: z[k] for k in z.files}
    else:
        t = time.time()
        clips = _source_clips(m)
        data = {}
        for name, split, cap in (
            ("train", m.train_split, m.max_train_clips),
            ("eval", m.eval_split, m.max_eval_clips),
        ):
            chosen = [c for c in clips[split] if len(c[1]) >= m.min_frames]
            chosen = chosen[:cap] if cap > 0 else chosen
            for k, v in _retarget_split(chosen, m, print_fn).items():
                data[f"{name}_{k}"] = v
        data["fps"] = np.float64(m.fps)
        data["config"] = np.array(json.dumps(dataclasses.asdict(m)))
        tmp = path + ".tmp.npz"
        try:
            os.makedirs(os.path.dirname(path), exist_ok=True)
            np.savez(tmp, **data)
            os.replace(tmp, path)
        except OSError as e:  # a cache is an optimisation: a folder we may not write is fine
            print_fn(f"reference motions not cached ({path}: {e.strerror or e})")
        else:
            print_fn(f"reference motions cached in {path} ({time.time() - t:.0f} s)")
    out = {}
    for name in ("train", "eval"):
        q, n = data[f"{name}_qpos"], data[f"{name}_lengths"]
        if len(q) == 0:
            raise ValueError(
                f"motions: no {name} clips of at least {m.min_frames} frames in split "
                f"{m.train_split if name == 'train' else m.eval_split!r} of {m.source} "
                f"(num_clips={m.num_clips}); generate more clips"
            )
        try:
            out[name] = refs.make_reference_set(
                [q[i, : n[i]] for i in range(len(q))], float(data["fps"]), dt=dt,
                min_frames=min_frames,
            )  # fmt: skip
        except ValueError as e:
            err = _cached_clip_error(e, path, name, data[f"{name}_ids"])
            if err is None:
                raise
            raise err from e
        out[f"{name}_ids"] = data[f"{name}_ids"]
    return out


def _cached_clip_error(e: ValueError, path: str, split: str, ids):
    """make_reference_set's ``qpos[i]: ...`` error on a cached split, as a MotionDataError
    naming the cache file, the field (``train_qpos[i]``) and the clip's id (None for an error
    about no one clip)."""
    match = re.match(r"qpos\[(\d+)\]: (.*)", str(e), re.DOTALL)
    if match is None:
        return None
    i, reason = int(match.group(1)), match.group(2)
    clip = f"clip id {ids[i]}" if i < len(ids) else f"clip {i}"
    return MotionDataError(
        f"{clip} of the cached {split} split: {reason}",
        path=path,
        field=f"{split}_qpos[{i}]",
    )


def save_reference_set(path: str, r: refs.ReferenceSet) -> None:
    """A ReferenceSet as an .npz (already at the control rate)."""
    np.savez(path, **{k: np.asarray(getattr(r, k)) for k in ("qpos", "qvel", "keypoints",
                                                            "lengths")}, dt=r.dt)  # fmt: skip


# --------------------------------------------------------------------------------------------
# Networks and parameters


def network_factory(p: PPOConfig):
    from brax.training.agents.ppo import networks as ppo_networks

    return functools.partial(
        ppo_networks.make_ppo_networks,
        policy_hidden_layer_sizes=tuple(p.policy_hidden_layer_sizes),
        value_hidden_layer_sizes=tuple(p.value_hidden_layer_sizes),
        policy_obs_key=p.policy_obs_key,
        value_obs_key=p.value_obs_key,
    )


def _obs_shapes(layout: Mapping[str, Any]) -> dict[str, tuple[int]]:
    return {k: (int(n),) for k, n in layout["observation_size"].items()}


def make_networks(p: PPOConfig, layout: Mapping[str, Any]):
    from brax.training.acme import running_statistics

    normalize = running_statistics.normalize if p.normalize_observations else (lambda x, y: x)
    return network_factory(p)(
        _obs_shapes(layout), int(layout["action_size"]), preprocess_observations_fn=normalize
    )


def init_params(p: PPOConfig, layout: Mapping[str, Any], seed: int = 0):
    """Freshly initialised (normalizer, policy, value), the shapes a checkpoint restores into."""
    from brax.training.acme import running_statistics, specs

    net = make_networks(p, layout)
    k1, k2 = jax.random.split(jax.random.PRNGKey(seed))
    spec = {k: specs.Array(s, jnp.dtype("float32")) for k, s in _obs_shapes(layout).items()}
    return (
        running_statistics.init_state(spec),
        net.policy_network.init(k1),
        net.value_network.init(k2),
    )


def initial_params(p: PPOConfig, layout: Mapping[str, Any], seed: int = 0):
    """:func:`init_params` with the first policy set by ``p.policy_mean_init_scale`` and
    ``p.init_noise_std``: Brax's tanh-normal policy's last layer outputs [mean, scale] (scale
    = softplus(.) + 0.001); the mean half of its kernel and bias is multiplied by the mean
    scale, the scale half's kernel by 0.01 and its bias set so that the std starts at
    ``init_noise_std`` everywhere."""
    norm, policy, value = init_params(p, layout, seed)
    if p.policy_mean_init_scale is None and p.init_noise_std is None:
        return norm, policy, value
    layers = policy["params"]
    last = max(layers, key=lambda k: int(k.split("_")[-1]))
    kernel, bias = layers[last]["kernel"], layers[last]["bias"]
    n = kernel.shape[-1] // 2
    if p.policy_mean_init_scale is not None:
        m = float(p.policy_mean_init_scale)
        kernel, bias = kernel.at[:, :n].multiply(m), bias.at[:n].multiply(m)
    if p.init_noise_std is not None:
        std = float(p.init_noise_std)
        if not std > 0.001:
            raise ValueError(f"ppo.init_noise_std: expected > 0.001, got {std}")
        kernel = kernel.at[:, n:].multiply(0.01)
        bias = bias.at[n:].set(float(np.log(np.expm1(std - 0.001))))  # softplus^-1
    layers = {**layers, last: {**layers[last], "kernel": kernel, "bias": bias}}
    return norm, {**policy, "params": layers}, value


def _params_tree(params) -> dict[str, Any]:
    norm, policy, value = params
    return {
        "normalizer": {
            "count": norm.count, "mean": norm.mean, "std": norm.std,
            "summed_variance": norm.summed_variance,
        },
        "policy": policy,
        "value": value,
    }  # fmt: skip


def _params_from_tree(tree, template):
    norm = template[0].replace(**tree["normalizer"])
    return (norm, tree["policy"], tree["value"])


def make_policy_fn(p: PPOConfig, layout: Mapping[str, Any], params, *, deterministic=True):
    """policy(obs dict, key) -> (action [29], extras), Brax's inference function."""
    from brax.training.agents.ppo import networks as ppo_networks

    make = ppo_networks.make_inference_fn(make_networks(p, layout))
    return make(params, deterministic=deterministic)


# --------------------------------------------------------------------------------------------
# Training


class TrainResult(NamedTuple):
    params: Any  # (normalizer, policy, value)
    step: int  # env steps done over all runs
    start_step: int  # where this run started (0 unless it resumed)
    metrics: dict[str, float]  # every progress_fn metric of the last step logged
    layout: dict[str, Any]
    history: list[tuple[int, dict[str, float]]]  # every progress_fn call of this run
    wall_s: float


def _checkpointer(cfg: ControllerConfig, workdir: str, *, read_only: bool = False):
    from hvla_jax.checkpoint import Checkpointer

    # a checkpoint that predates a field was made with its legacy value, not today's default
    defaults = to_dict(ControllerConfig())
    defaults["env"].update(LEGACY_ENV)
    defaults["motions"]["retarget_foot_slide"] = LEGACY_FOOT_SLIDE
    return Checkpointer(workdir, to_dict(cfg), must_match=MUST_MATCH, defaults=defaults,
                        read_only=read_only)  # fmt: skip


def _optimizer_info(ckpt, step: int) -> dict[str, Any] | None:
    """What checkpoint ``step`` says of the optimizer state it holds (``extra["optimizer"]``:
    the leaves' tree paths, shapes and dtypes), or None for a checkpoint without one (saved
    before optimizer states were) or whose extra cannot be read (the full restore then names
    the problem)."""
    import orbax.checkpoint as ocp

    try:
        extra = ckpt.manager.restore(step, args=ocp.args.Composite(extra=ocp.args.JsonRestore()))
        info = extra["extra"].get("optimizer")
    except Exception:  # noqa: BLE001 - an unreadable extra is reported by the full restore
        return None
    return info if isinstance(info, dict) and "shapes" in info else None


def _restore_step(ckpt, template, step: int):
    """(params, optimizer state or None, extra) of checkpoint ``step``: the optimizer state as
    ``{"paths", "leaves"}`` (the flattened leaves of Brax's, host arrays) where it was saved.
    Orbax restores a whole tree or nothing, so the optimizer leaves are restored whenever they
    are there (shaped as ``extra["optimizer"]`` says), even by a caller that needs the policy
    only."""
    tree = _params_tree(template)
    info = _optimizer_info(ckpt, step)
    if info is not None:
        tree["optimizer"] = {
            f"{i:03d}": jax.ShapeDtypeStruct(tuple(shape), jnp.dtype(dtype))
            for i, (shape, dtype) in enumerate(zip(info["shapes"], info["dtypes"], strict=True))
        }
    out, extra = ckpt.restore(tree, step)
    optimizer = None
    if info is not None:
        leaves = out.pop("optimizer")
        optimizer = {
            "paths": list(info["paths"]),
            "leaves": [np.asarray(leaves[f"{i:03d}"]) for i in range(len(info["shapes"]))],
        }
    return _params_from_tree(out, template), optimizer, extra


def restore_latest(workdir: str, cfg: ControllerConfig, layout: Mapping[str, Any], ckpt=None):
    """(params, step) of the latest checkpoint in ``workdir``, or (None, 0) when there is none.
    Raises CheckpointError when its observation layout differs from ``layout``."""
    params, step, _ = _restore_latest_state(workdir, cfg, layout, ckpt)
    return params, step


def _restore_latest_state(workdir, cfg: ControllerConfig, layout: Mapping[str, Any], ckpt=None):
    """:func:`restore_latest` and the checkpoint's optimizer state (None where it has none):
    (params, step, optimizer)."""
    ckpt = ckpt or _checkpointer(cfg, workdir)
    step = ckpt.latest_step()
    if step is None:
        return None, 0, None
    layout_path = os.path.join(workdir, LAYOUT_FILE)
    if os.path.exists(layout_path):
        check_layout(read_layout(workdir), layout, layout_path)
    template = init_params(cfg.ppo, layout)
    params, optimizer, extra = _restore_step(ckpt, template, step)
    check_layout(
        extra.get("layout", {}), layout, os.path.join(ckpt.workdir, "checkpoints", str(step))
    )
    return params, int(extra.get("env_steps", step)), optimizer


def _leaf_spec(x) -> tuple[list[int], str]:
    return [int(n) for n in np.shape(x)], str(np.dtype(x.dtype))


def _unreplicate(x) -> np.ndarray:
    """A host copy of one device's slice of a replicated (leading device axis) array."""
    return np.asarray(jax.device_get(x.addressable_shards[0].data))[0]


class _OptimizerHook:
    """Hands Brax's PPO a restored optimizer state and reads back the one it trains to.

    Brax 0.14.2 builds ``TrainingState.optimizer_state`` fresh (``optimizer.init``) in every
    ``train`` call and offers no argument to restore one. Each epoch passes its input and output
    ``(training_state, env_state[, metrics])`` through ``brax...ppo.train._strip_weak_type``;
    this hook, installed in its place for one ``train`` call:

    * on the first input, replaces the fresh optimizer state by ``restored`` (the flattened
      leaves of a checkpoint's, as :func:`_restore_step` returns them), put on the devices with
      the fresh state's own sharding (so the epoch compiles as before), provided the paths,
      shapes and dtypes agree (else it prints that Adam restarts and leaves Brax's);
    * keeps every epoch output's (env_steps, optimizer state), for the checkpoint written
      after it (:meth:`latest`).
    """

    def __init__(self, restored: dict[str, Any] | None, print_fn: Callable[[str], None]):
        self.pending = restored
        self.print_fn = print_fn
        self._last = None

    def wrap(self, strip, training_state_cls):
        def hook(tree):
            if isinstance(tree, tuple) and tree and isinstance(tree[0], training_state_cls):
                if len(tree) == 2 and self.pending is not None:
                    tree = (self._swap(tree[0]), *tree[1:])
                out = strip(tree)
                if len(tree) == 3:
                    self._last = (out[0].env_steps, out[0].optimizer_state)
                return out
            return strip(tree)

        return hook

    def missed(self) -> str | None:
        """After an epoch of Brax's loop: what this hook failed to do, once (the Brax installed
        does not pass its epochs through ``_strip_weak_type`` as 0.14.2 does), else None."""
        if getattr(self, "_warned", False):
            return None
        what = None
        if self.pending is not None:
            what = "the checkpoint's optimizer state was never handed to Brax: Adam restarted"
        elif self._last is None:
            what = "the optimizer state could not be read: checkpoints resume with a fresh Adam"
        if what is None:
            return None
        self._warned = True
        return f"{what} (this Brax's PPO does not pass its epochs through _strip_weak_type)"

    def _swap(self, ts):
        restored, self.pending = self.pending, None
        fresh, treedef = jax.tree_util.tree_flatten_with_path(ts.optimizer_state)
        paths = [jax.tree_util.keystr(p) for p, _ in fresh]
        specs = [([int(n) for n in x.shape[1:]], str(x.dtype)) for _, x in fresh]
        saved = [_leaf_spec(x) for x in restored["leaves"]]
        if paths != restored["paths"] or specs != saved:
            self.print_fn(
                "the checkpoint's optimizer state does not fit this run's optimizer "
                f"({len(saved)} saved leaves, {len(specs)} here; ppo.max_grad_norm changed?): "
                "Adam's moments and step count restart"
            )
            return ts
        leaves = [
            jax.device_put(np.broadcast_to(new.astype(cur.dtype), cur.shape), cur.sharding)
            for (_, cur), new in zip(fresh, restored["leaves"], strict=True)
        ]
        return ts.replace(optimizer_state=jax.tree_util.tree_unflatten(treedef, leaves))

    def latest(self, step: int):
        """(leaves as {"000": ...}, {"paths", "shapes", "dtypes"}) of the optimizer state after
        env step ``step`` of this call (Brax's count): the checkpoint's ``optimizer`` subtree and
        its ``extra["optimizer"]``; None when no epoch output is at that step."""
        if self._last is None:
            return None
        steps, state = self._last
        if hasattr(steps, "lo"):  # Brax's UInt64(hi, lo)
            done = int(_unreplicate(steps.hi)) * 2**32 + int(_unreplicate(steps.lo))
        else:
            done = int(_unreplicate(steps))
        if done != int(step):
            return None
        flat = jax.tree_util.tree_flatten_with_path(state)[0]
        leaves = [_unreplicate(x) for _, x in flat]
        info = {
            "paths": [jax.tree_util.keystr(p) for p, _ in flat],
            "shapes": [_leaf_spec(x)[0] for x in leaves],
            "dtypes": [_leaf_spec(x)[1] for x in leaves],
        }
        return {f"{i:03d}": x for i, x in enumerate(leaves)}, info


def _run_seed(seed: int, done: int) -> int:
    """The seed Brax is given for a call that starts at env step ``done``: ``seed`` itself for
    a fresh run (as always), else a hash of (seed, done) in [0, 2**31) (PRNGKey keeps 32 bits,
    so ``seed + done`` would replay keys past 2**32 env steps)."""
    if done == 0:
        return int(seed)
    h = hashlib.sha256(f"hvla-ppo-resume/{int(seed)}/{int(done)}".encode()).digest()
    return int.from_bytes(h[:4], "little") & 0x7FFFFFFF


def _epoch_plan(p: PPOConfig, done: int) -> tuple[int, int, int]:
    """(num_timesteps, num_evals, env steps per epoch) to pass Brax for the steps left.

    Epochs (= checkpoints) are the config's length (num_timesteps / (num_evals - 1)), the last
    one shortened so that a resumed run stops at ``p.num_timesteps`` (rounded up to one
    training step, batch_size * unroll_length * num_minibatches env steps).
    """
    unit = p.batch_size * p.unroll_length * p.num_minibatches * max(p.num_resets_per_eval, 1)
    evals_after_init = max(p.num_evals - 1, 1)
    epoch = int(np.ceil(p.num_timesteps / (evals_after_init * unit))) * unit
    left = max(p.num_timesteps - done, 0)
    if left == 0:
        return 0, 1, epoch
    epochs = int(np.ceil(left / epoch))
    k = int(np.ceil(left / (epochs * unit)))  # Brax's training steps per epoch
    return epochs * k * unit, epochs + 1, k * unit


def _fixed_randomization(model, rng: jax.Array, *, seed: int):
    """:func:`tracking_env.domain_randomize` with keys drawn from ``ppo.seed`` alone.

    Brax draws the randomisation keys (one per environment slot, once per ``train`` call) from
    the seed it is given, which moves on with each resumed call. Drawn from the config's seed
    instead, every call of a resumed run trains on the same randomised physics, as one
    uninterrupted run does; and since the batched model is a constant of the compiled epoch,
    a resumed call compiles the same program as the call before (a persistent compilation
    cache then skips the compile).
    """
    key = jax.random.fold_in(jax.random.PRNGKey(seed), jax.process_index())  # one set per host
    keys = jax.random.split(key, rng.shape[0])
    return te.domain_randomize(model, keys)


def _check_ppo(p: PPOConfig) -> None:
    if p.batch_size * p.num_minibatches % p.num_envs:
        raise ValueError(
            f"ppo: batch_size * num_minibatches ({p.batch_size} * {p.num_minibatches}) must be a "
            f"multiple of num_envs ({p.num_envs}) (Brax's PPO)"
        )
    if p.num_timesteps <= 0 or p.num_envs <= 0:
        raise ValueError("ppo: num_timesteps and num_envs must be positive")
    if not 0.0 <= p.adaptive_clip_mix <= 1.0:
        raise ValueError(
            f"ppo.adaptive_clip_mix: expected a share in [0, 1], got {p.adaptive_clip_mix}"
        )
    if p.adaptive_clip_interval < 0:
        raise ValueError(
            f"ppo.adaptive_clip_interval: expected env steps >= 0, got {p.adaptive_clip_interval}"
        )
    devices = jax.local_device_count()
    if p.max_devices_per_host:
        devices = min(devices, p.max_devices_per_host)
    if p.batch_size % devices:
        # Brax's epoch runs on each local device with num_envs / devices envs and splits their
        # batch_size * num_minibatches / devices rows into num_minibatches minibatches.
        raise ValueError(
            f"ppo.batch_size ({p.batch_size}) must split evenly over the {devices} local "
            "devices used (each takes batch_size / devices of every minibatch; "
            "ppo.max_devices_per_host limits them)"
        )
    devices *= jax.process_count()
    if p.num_envs % devices:
        raise ValueError(
            f"ppo: num_envs ({p.num_envs}) must split evenly over the {devices} devices used "
            "(ppo.max_devices_per_host limits them)"
        )


def _brax_jax_compat() -> None:
    """Brax 0.14.2's PPO calls ``jax.device_put_replicated``, which jax 0.10 removed (it now
    raises AttributeError); put back its documented equivalent: a leading device axis, one
    shard per device."""
    try:
        jax.device_put_replicated  # noqa: B018
        return
    except AttributeError:
        pass

    def device_put_replicated(x, devices):
        # Placed by an identity pmap over Brax's axis name, so the arrays carry exactly the
        # sharding that Brax's pmapped epoch returns: the epoch's second call then reuses the
        # first one's executable (arrays on a mesh of another axis name made XLA compile the
        # whole PPO epoch a second time: 66 s of a tiny CPU run, minutes of a GPU one).
        from brax.training.agents.ppo import train as ppo_train

        devices = list(devices)
        axis = getattr(ppo_train, "_PMAP_AXIS_NAME", "i")
        ident = jax.pmap(lambda a: a, axis_name=axis, devices=devices)

        def put(a):
            a = jnp.asarray(a)
            return ident(jnp.broadcast_to(a, (len(devices), *a.shape)))

        return jax.tree_util.tree_map(put, x)

    jax.device_put_replicated = device_put_replicated


def _evaluator_unpmap(unpmap: Callable[[Any], Any]) -> Callable[[Any], Any]:
    """Brax's ``ppo.train._unpmap`` (device 0's slice of the replicated TrainingState: the
    params its evaluator, ``policy_params_fn`` and the caller get), each array then copied
    through the host onto the default device: uncommitted, with no mesh and no weak type.

    Brax's ``acting.Evaluator`` donates to each ``generate_eval_unroll`` call the env state
    that the call before returned. The first one is ``jax.jit(eval_env.reset)``'s: uncommitted
    (its only input is a PRNG key), without a mesh. Every later one is an unroll's, which is
    committed to the params' sharding, and with one local device jax 0.10's pmap leaves the
    params on a one-device ``Mesh('i')`` that this state then carries in its type (traced on
    the CPU with ``jax_explain_cache_misses``; the H200's jax 0.11.2 compiled twice too). And the
    initial normalizer's ``std_eps`` is weakly typed (Brax strips weak types from its epochs'
    outputs only). So the first evaluation after a training epoch missed jit's cache and
    compiled the whole eval program a second time (38 s of a tiny CPU run, 110-140 s on an
    H200). Uncommitted params keep every unroll's output uncommitted, as the first state is.
    The values are unchanged (a copy of a few MB per epoch), and the TrainingState the epochs
    train on is not touched.
    """

    def leaf(x):
        if not isinstance(x, jax.Array):
            return x
        return jnp.asarray(np.asarray(x), dtype=x.dtype)

    def host(tree):
        return jax.tree_util.tree_map(leaf, unpmap(tree))

    return host


@contextlib.contextmanager
def _evaluator_inputs(ppo_train):
    """Brax's ``ppo.train._unpmap`` is :func:`_evaluator_unpmap` of it while inside: the eval
    program compiles once per ``train`` call, not twice (a no-op for a Brax without one)."""
    unpmap = getattr(ppo_train, "_unpmap", None)
    if unpmap is None:
        yield
        return
    ppo_train._unpmap = _evaluator_unpmap(unpmap)
    try:
        yield
    finally:
        ppo_train._unpmap = unpmap


def train_controller(
    cfg_or_config_dict: ControllerConfig | Mapping[str, Any],
    workdir: str,
    *,
    references: refs.ReferenceSet | None = None,
    eval_references: refs.ReferenceSet | None = None,
    progress_fn: Callable[[int, Mapping[str, Any]], None] | None = None,
    policy_params_fn: Callable[[int, Any], None] | None = None,
    print_fn: Callable[[str], None] = print,
) -> TrainResult:
    """Train (or continue training) the tracking controller in ``workdir``.

    references / eval_references: the clips to train on / Brax's evaluator runs on (default:
      :func:`load_references` of ``cfg.motions``, train and held-out test split).
    progress_fn: ``(step, metrics)``, step counted over all runs (default: console +
      TensorBoard under ``workdir/tb``).
    policy_params_fn: ``(step, params)`` after every epoch (and at the start, with the
      restored or initial params).
    Returns :class:`TrainResult`. Raises CheckpointError when ``workdir`` holds a run of another
    env/network config or observation layout.
    """
    from brax.training.agents.ppo import train as ppo_train

    _brax_jax_compat()
    cfg = as_config(cfg_or_config_dict)
    p = cfg.ppo
    _check_ppo(p)
    workdir = os.path.abspath(workdir)
    ckpt = _checkpointer(cfg, workdir)  # refuses another config (config.json)
    layout = observation_layout(cfg)
    restored, done, optimizer = _restore_latest_state(workdir, cfg, layout, ckpt)
    layout_path = os.path.join(workdir, LAYOUT_FILE)
    tmp = f"{layout_path}.tmp{os.getpid()}"
    with open(tmp, "w") as f:
        json.dump(layout, f, indent=2)
    os.replace(tmp, layout_path)  # whole or not at all

    close = None
    if progress_fn is None:
        from hvla_jax.progress import make_progress_fn

        # (with ppo.run_evals off, Brax reports the epoch's losses instead of eval/ figures)
        keys = ("eval/episode_reward", "eval/avg_episode_length", "eval/episode_keypoint_error_per_step",
                "episode/sum_reward", "episode/length", "episode/clip_end", "episode/keypoint_error_per_step",
                "training/policy_loss", "training/v_loss", "training/sps", "training/walltime")  # fmt: skip
        progress_fn, close = make_progress_fn(
            os.path.join(workdir, "tb"), console_keys=keys, print_fn=print_fn
        )

    num_timesteps, num_evals, epoch = _epoch_plan(p, done)
    if num_timesteps == 0:
        print_fn(f"{workdir}: already trained {done} of {p.num_timesteps} env steps")
        if close:
            close()
        return TrainResult(restored, done, done, {}, layout, [], 0.0)
    if restored is not None:
        print_fn(f"resuming from env step {done} ({workdir}/checkpoints/{done})")
        if optimizer is None:
            print_fn(
                f"checkpoint {done} holds no optimizer state (saved before checkpoints had "
                "one): Adam's moments and step count restart"
            )
    elif p.policy_mean_init_scale is not None or p.init_noise_std is not None:
        restored = initial_params(p, layout, p.seed)  # Brax starts from what it restores

    if references is None or eval_references is None:
        loaded = load_references(
            cfg.motions,
            workdir=workdir,
            dt=cfg.env.ctrl_dt,
            min_frames=int(max(cfg.env.lookahead)) + 2,
            print_fn=print_fn,
        )
        references = references if references is not None else loaded["train"]
        eval_references = eval_references if eval_references is not None else loaded["eval"]
    weights = _clip_weights_for_run(cfg, workdir, layout, restored, done, references, print_fn)
    env = make_env(cfg.env, references, clip_weights=weights)
    eval_env = make_env(cfg.env, eval_references, evaluation=True)
    randomizer = (
        functools.partial(_fixed_randomization, seed=p.seed)
        if cfg.env.domain_randomization
        else None
    )

    history: list[tuple[int, dict[str, float]]] = []

    def progress(step, metrics):
        host = {k: float(np.asarray(v)) for k, v in metrics.items() if np.ndim(v) == 0}
        history.append((done + int(step), host))
        progress_fn(done + int(step), host)

    hook = _OptimizerHook(optimizer, print_fn)

    def on_params(step, make_policy, params):
        del make_policy
        opt = hook.latest(int(step))
        step = done + int(step)
        if step > done:
            if strip is not None and (note := hook.missed()):
                print_fn(note)
            tree, extra = _params_tree(params), {"env_steps": step, "layout": layout}
            if opt is not None:
                tree["optimizer"], extra["optimizer"] = opt
            ckpt.save(step, tree, extra=extra)
            ckpt.wait()
        if policy_params_fn is not None:
            policy_params_fn(step, params)

    strip = getattr(ppo_train, "_strip_weak_type", None)
    if strip is not None:
        ppo_train._strip_weak_type = hook.wrap(strip, ppo_train.TrainingState)
    else:  # another Brax: no hook to carry the optimizer state through
        print_fn("brax has no ppo.train._strip_weak_type: the optimizer state is not "
                 "checkpointed, and Adam restarts on every resume")  # fmt: skip
    t0 = time.time()
    try:
        with _evaluator_inputs(ppo_train):  # the eval program compiles once, not twice
            _, params, _ = ppo_train.train(
                environment=env,
                eval_env=eval_env,
                num_timesteps=num_timesteps,
                num_evals=num_evals,
                episode_length=p.episode_length,
                num_envs=p.num_envs,
                batch_size=p.batch_size,
                num_minibatches=p.num_minibatches,
                unroll_length=p.unroll_length,
                num_updates_per_batch=p.num_updates_per_batch,
                learning_rate=p.learning_rate,
                entropy_cost=p.entropy_cost,
                discounting=p.discounting,
                gae_lambda=p.gae_lambda,
                clipping_epsilon=p.clipping_epsilon,
                max_grad_norm=p.max_grad_norm,
                reward_scaling=p.reward_scaling,
                normalize_observations=p.normalize_observations,
                num_resets_per_eval=p.num_resets_per_eval,
                num_eval_envs=p.num_eval_envs,
                deterministic_eval=p.deterministic_eval,
                run_evals=p.run_evals,
                log_training_metrics=p.log_training_metrics,
                training_metrics_steps=p.training_metrics_steps or epoch,
                action_repeat=1,
                network_factory=network_factory(p),
                wrap_env_fn=functools.partial(
                    wrap_for_training, episode_stats=p.log_training_metrics
                ),
                randomization_fn=randomizer,
                max_devices_per_host=p.max_devices_per_host or None,
                # A resumed run draws new env/eval keys (the same seed would replay run 1's).
                seed=_run_seed(p.seed, done),
                restore_params=restored,
                progress_fn=progress,
                policy_params_fn=on_params,
            )
    finally:
        if strip is not None:
            ppo_train._strip_weak_type = strip
        ckpt.close()
        if close:
            close()
    wall = time.time() - t0
    step = done + num_timesteps
    return TrainResult(params, step, done, _last_step_metrics(history), layout, history, wall)


def _last_step_metrics(history: list[tuple[int, dict[str, float]]]) -> dict[str, float]:
    """Every metric reported at the last step of ``history``: Brax's epoch figures, and with
    ppo.log_training_metrics the episode statistics it logs at the same step just before."""
    if not history:
        return {}
    last = history[-1][0]
    return {k: v for s, m in history if s == last for k, v in m.items()}


# --------------------------------------------------------------------------------------------
# Loading a trained policy


def load_policy(
    workdir: str,
    *,
    expected_layout: Mapping[str, Any] | None = None,
    step: int | None = None,
):
    """(cfg, params, layout, step) of a trained controller in ``workdir`` (a work directory or
    an :func:`export_policy` directory, whose value network is a fresh one: inference does not
    use it).

    expected_layout: the layout of the env the policy will drive (:func:`observation_layout`);
      a checkpoint with another one raises CheckpointError naming the file and what differs.
    """
    from hvla_jax import checkpoint as ck

    saved_cfg = read_config(workdir)
    layout_path = os.path.join(workdir, LAYOUT_FILE)
    saved_layout = read_layout(workdir)
    if expected_layout is not None:
        check_layout(saved_layout, expected_layout, layout_path)
    template = init_params(saved_cfg.ppo, saved_layout)
    meta = ck.read_export(workdir)
    if meta is not None:
        tree = _params_tree(template)
        want = {k: tree[k] for k in ("normalizer", "policy")}
        tree = ck.restore_export(workdir, want, "policy", step)
        tree["value"] = template[2]
        return saved_cfg, _params_from_tree(tree, template), saved_layout, int(meta.get("step", 0))
    if not os.path.isdir(os.path.join(workdir, "checkpoints")):
        raise CheckpointError("no checkpoint to load", path=workdir)
    ckpt = _checkpointer(saved_cfg, workdir, read_only=True)  # loading writes nothing
    try:
        step = ckpt.latest_step() if step is None else step
        if step is None:
            raise CheckpointError("no checkpoint to load", path=workdir)
        params, _, extra = _restore_step(ckpt, template, step)
    finally:
        ckpt.close()
    check_layout(
        extra.get("layout", {}), saved_layout, os.path.join(workdir, "checkpoints", str(step))
    )
    return saved_cfg, params, saved_layout, int(step)


def export_policy(workdir: str, out_dir: str, *, step: int | None = None) -> str:
    """The trained policy (observation normaliser + policy network; no value network) in
    ``out_dir`` with its config and observation layout, loadable by :func:`load_policy`."""
    from hvla_jax import checkpoint as ck

    _, params, _, step = load_policy(workdir, step=step)
    tree = _params_tree(params)
    return ck.write_export(workdir, out_dir, {k: tree[k] for k in ("normalizer", "policy")},
                           kind="policy", files=("config.json", LAYOUT_FILE, "eval.json"),
                           step=step)  # fmt: skip
