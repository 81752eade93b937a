"""Brax's PPO evaluator compiles its eval program once per ``train`` call (hvla_jax.control.ppo).

Brax's ``acting.Evaluator`` donates to each ``generate_eval_unroll`` call the env state the call
before returned: the first, ``jax.jit(reset)``'s, uncommitted and without a mesh; the later ones
committed to the params' device (with one local device, on jax 0.10's one-device pmap mesh).
The initial normalizer's ``std_eps`` was also weakly typed. So the first eval after a training
epoch compiled the eval program a second time (110-140 s on an H200); a toy env keeps the
test fast.
"""

from __future__ import annotations

import collections
import functools

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs import base as brax_base
from jax import monitoring

from hvla_jax.control import ppo

_COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"


class _ToyEnv(brax_base.Env):
    """A point that the action pushes; every leaf strongly typed float32 (as the tracking env's
    state), so only what Brax and jax do to the params and state can make a second compile."""

    def reset(self, rng):
        del rng
        zero = jnp.zeros((), jnp.float32)
        return brax_base.State(
            pipeline_state=None, obs=jnp.zeros(3, jnp.float32), reward=zero, done=zero,
            metrics={"dist": zero}, info={},
        )  # fmt: skip

    def step(self, state, action):
        obs = state.obs + 0.1 * jnp.tanh(action).astype(jnp.float32)
        dist = jnp.sum(obs**2)
        return state.replace(obs=obs, reward=-dist, metrics={**state.metrics, "dist": dist})

    @property
    def observation_size(self):
        return 3

    @property
    def action_size(self):
        return 3

    @property
    def backend(self):
        return "toy"


def _train_counting_eval_compiles(patched: bool):
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo_train

    ppo._brax_jax_compat()
    counts = collections.Counter()

    def listener(event, duration, **kwargs):
        del duration
        if event == _COMPILE_EVENT:
            counts[kwargs.get("fun_name")] += 1

    history = []
    monitoring.register_event_duration_secs_listener(listener)
    try:
        train = functools.partial(
            ppo_train.train, environment=_ToyEnv(), num_timesteps=3 * 64, num_evals=4,
            episode_length=8, num_envs=4, batch_size=4, num_minibatches=4, unroll_length=4,
            num_updates_per_batch=1, num_eval_envs=2, run_evals=True, seed=3,
            network_factory=functools.partial(ppo_networks.make_ppo_networks,
                                              policy_hidden_layer_sizes=(8,),
                                              value_hidden_layer_sizes=(8,)),
            progress_fn=lambda step, metrics: history.append(
                (int(step), float(metrics["eval/episode_reward"]))),
        )  # fmt: skip
        if patched:
            with ppo._evaluator_inputs(ppo_train):  # as train_controller calls Brax
                _, params, _ = train()
            assert ppo_train._unpmap.__name__ == "_unpmap"  # Brax's own again
        else:
            _, params, _ = train()
    finally:
        monitoring.unregister_event_duration_listener(listener)
    return counts["jit(generate_eval_unroll)"], history, params


def test_brax_evaluator_compiles_once_per_train_call():
    compiles, history, params = _train_counting_eval_compiles(patched=True)
    assert [s for s, _ in history] == [0, 64, 128, 192]  # 4 evaluations: before, 3 epochs
    assert compiles == 1, f"jit(generate_eval_unroll) compiled {compiles} times for 4 evals"
    for leaf in jax.tree_util.tree_leaves(params):
        assert isinstance(leaf.sharding, jax.sharding.SingleDeviceSharding)
        assert not jax.typeof(leaf).weak_type
    # the same evaluations (values) as Brax's own _unpmap
    plain, plain_history, plain_params = _train_counting_eval_compiles(patched=False)
    assert plain == 2  # Brax's own _unpmap: the eval program compiles again after epoch 1
    np.testing.assert_array_equal(np.array(history), np.array(plain_history))
    jax.tree_util.tree_map(
        lambda a, b: np.testing.assert_array_equal(np.asarray(a), np.asarray(b)),
        params, plain_params,
    )  # fmt: skip
