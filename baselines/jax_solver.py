"""rejax (JAX) learners as the warm-started inner solver of Algorithm 1: `learner = "rejax:PPO"` (`rejax:SAC`,
`rejax:TD3`, `rejax:DDPG`) on the JAX port of the run's env (`icrl_bench.envs.jax`), behind the `jax` extra.

Training is one jitted loop of the learner's own iterations (`_train_chunk`) on the rule's surrogate as a pure array
function (`array_surrogate`: eq. 8 with weights (lam, rho), or an `ArrayShapingRule`'s own, e.g. IPO's barrier with
(t, eps), the state-wise multipliers' padded table); the function is static and its weights are traced inputs (the
surrogate env's params, the replay buffer's fields), so that no outer iteration and no in-learner update compiles anew,
and a second run of the same settings in the process reuses the first one's programs. The surrogate sees the
observation each step was taken from (the env's state before the step, the buffer's stored obs). Every training step is
accounted inside the env's state (`Account`: sum_t Relu(g), the violating steps, each ended episode's costs for
in-learner rules, the steps a safety layer changed); the host adds each chunk's sums in float64.

A safety layer with the env's exact model (`safety-layer`, model = "exact") runs as the port's `ExactFilter`
(envs/jax/safety.py) inside the training env's step and in evaluation, as the SB3 solver's `ProjectionWrapper` does:
PPO keeps the action it sampled (the filter is part of the env to it), the off-policy learners store the executed one.

What rejax 0.1.3 gets wrong for the suite, and the subclasses here fix:
- it treats gymnax's `done` (terminated or time limit) as termination: no bootstrap at a truncation. PPO here adds
  gamma * V(s') to a truncated step's reward (SB3's way), s' the step's own observation (`info["next_obs"]`, before
  the auto-reset); the off-policy learners store done = terminated and next_obs = s' (rejax stored the next
  episode's first observation, harmless only because it never bootstrapped from it);
- its replay buffer samples without replacement by probabilities (a pass over the whole buffer per batch): sampled
  here uniformly with replacement from the filled part, as SB3 does;
- its TD3 unpacks exactly two critics and fixes both networks at 64x64 swish: DDPG here is TD3 with one critic, no
  policy delay and no target noise, and `actor_kwargs` / `critic_kwargs` take `hidden_layer_sizes`.
"""

from __future__ import annotations

import functools
import json
import pickle
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any, NamedTuple, Protocol

import gymnasium as gym
import numpy as np

from icrl_bench.baselines.learners import check_discount, jax_environment, unknown_option

jax_environment()  # before JAX is first imported: the CPU flags that make runs repeat, the persistent cache

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import optax  # noqa: E402
from flax import linen as nn  # noqa: E402
from flax import struct  # noqa: E402
from gymnax.environments import environment  # noqa: E402
from rejax import PPO, SAC, TD3  # noqa: E402
from rejax.algos.algorithm import register_init  # noqa: E402
from rejax.buffers import Minibatch, ReplayBuffer  # noqa: E402
from rejax.networks import DeterministicPolicy, QNetwork  # noqa: E402

from icrl_bench.baselines.multipliers import (  # noqa: E402
    Lam,
    MultiplierRule,
    Multipliers,
    ShapingRule,
    TrainingCosts,
    total,
    update_every,
)
from icrl_bench.baselines.safety import SafetyLayer  # noqa: E402
from icrl_bench.baselines.safety_layer import SafetySettings, as_settings  # noqa: E402
from icrl_bench.baselines.solver import Evaluation  # noqa: E402
from icrl_bench.envs.jax import ConstrainedEnvironment, evaluation_starts, jax_env  # noqa: E402
from icrl_bench.envs.jax.evaluation import state_costs  # noqa: E402
from icrl_bench.envs.jax.safety import ExactFilter  # noqa: E402
from icrl_bench.suite.context import RunContext  # noqa: E402
from icrl_bench.suite.errors import RegistryError, did_you_mean  # noqa: E402
from icrl_bench.suite.spec import divisor_below, json_key  # noqa: E402
from icrl_bench.suite.store import ROLLOUT_FILE  # noqa: E402

PREFIX = "rejax:"


SurrogateFn = Callable[[Any, Any, Any, tuple[Any, ...], Any], Any]
"""A surrogate reward as a pure function `fn(xp, reward, cost, weights, obs)`: `xp` the array namespace (jax.numpy
here), `reward` of shape B, `cost` = Relu(g) of shape B + (m,), `weights` a tuple of arrays, `obs` the observations
the steps were taken from, shape B + the observation's shape (the learners always pass it; a surrogate that does not
read it, eq. 8 or IPO's barrier, may default it to None). It must be a module-level function (the same object every
outer iteration): it is a static part of the compiled programs, its weights are not."""


def eq8(xp: Any, reward: Any, cost: Any, weights: tuple[Any, ...], obs: Any = None) -> Any:
    """Eq. 8 as a `SurrogateFn`: r + lam . Relu(g) - rho/2 |Relu(g)|^2, weights (lam (m,), rho); `obs` unread."""
    lam, rho = weights
    return reward + xp.sum(cost * lam, axis=-1) - 0.5 * rho * xp.sum(cost * cost, axis=-1)


class ArrayShapingRule(ShapingRule, Protocol):
    """A `ShapingRule` whose surrogate is a pure array function, so that learners in JAX can train on it with its
    weights traced: `surrogate_fn(xp, reward, cost, weights, obs)` computes what `shaping(reward, cost, obs)` does,
    with `surrogate_weights` the rule's current weights (floats, tuples of floats or arrays), whose shapes and dtypes
    must not change from one outer iteration to the next (a new shape is a new compile). IPO's `BarrierRule` is one
    (obs unread); the state-wise multipliers are another, their host-side table handed over as a fixed-capacity padded
    table (keys, values, count) that the surrogate looks obs up in. A rule whose weights' shapes depend on the
    observation's width also brings `for_observations(d)`, the rule with its weights shaped for flattened
    observations of d entries, which `array_surrogate` calls before it reads the weights. (Beside `ShapingRule` in
    multipliers.py is where this protocol belongs; it is here while that file's schema work is in progress.)"""

    @property
    def surrogate_fn(self) -> SurrogateFn:
        """The surrogate as a module-level `SurrogateFn` (the same object for every t, weights, iteration)."""
        ...

    @property
    def surrogate_weights(self) -> tuple[Any, ...]:
        """The weights `surrogate_fn` takes now, e.g. IPO's (t, eps)."""
        ...


def array_surrogate(rule: MultiplierRule, m: int, obs_dim: int | None = None
                    ) -> tuple[SurrogateFn, tuple[jax.Array, ...]]:
    """The surrogate the JAX learners train on for `rule` (m constraints, flattened observations of `obs_dim`
    entries) and its weights as arrays (floats as float32, integers as int32): eq. 8 with (lam broadcast to (m,), rho)
    for a rule without `shaping`, the rule's own `surrogate_fn` and `surrogate_weights` (after
    `for_observations(obs_dim)` where the rule has it) for an `ArrayShapingRule`; a rule whose `shaping` runs only on
    the host is refused, naming it."""
    if getattr(rule, "shaping", None) is None:
        lam = np.broadcast_to(np.asarray(rule.lam, np.float32), (m,))
        return eq8, (jnp.asarray(lam), jnp.asarray(np.float32(rule.rho)))
    fn = getattr(rule, "surrogate_fn", None)
    if fn is None:
        raise ValueError(f"the rule {type(rule).__module__}.{type(rule).__qualname__} brings its own surrogate "
                         f"(`shaping`), which runs on the host, and has no `surrogate_fn` (an array function of traced "
                         f"weights, see ArrayShapingRule) for the JAX learners: use an SB3 or sbx: learner")
    shaped_for = getattr(rule, "for_observations", None)
    if shaped_for is not None:
        rule = shaped_for(obs_dim)
    return fn, tuple(jnp.asarray(_weight_array(w)) for w in rule.surrogate_weights)  # type: ignore[attr-defined]


def _weight_array(w: Any) -> np.ndarray:
    """A surrogate weight as the learners hold it: a numpy array of integers or booleans as int32 (a table's keys,
    its count), anything else (floats, Python numbers, tuples of them) as float32."""
    if isinstance(w, np.ndarray | np.integer | np.bool_) and w.dtype.kind in "iub":
        return np.asarray(w, np.int32)
    return np.asarray(w, np.float32)


def _default_weights(m: int) -> tuple[jax.Array, jax.Array]:
    """Eq. 8's weights with lam = rho = 0: what a fresh learner holds, and what its checkpoint keeps."""
    return jnp.zeros(m, jnp.float32), jnp.zeros((), jnp.float32)


# ---- the training env: the port with the surrogate reward and the account of every step ----------------------------


@struct.dataclass
class Account:
    """One training env's account. The first four and `projected` are this chunk's sums (zeroed before each chunk, added
    up on the host in float64); `disc` and `episode_*` are the running episode's gamma^t and costs; `ended*` sum the
    episodes ended in the current in-learner window (their count, discounted, plain and per-constraint discounted
    violation). `projected` (the steps whose action a safety layer changed) is None without a layer: no leaf, so the
    train state, and its checkpoint, is the same as before layers."""

    steps: jax.Array
    violation: jax.Array
    violation_steps: jax.Array
    violations: jax.Array
    disc: jax.Array
    episode_dviol: jax.Array
    episode_viol: jax.Array
    episode_each: jax.Array
    ended: jax.Array
    ended_dviol: jax.Array
    ended_viol: jax.Array
    ended_each: jax.Array
    projected: jax.Array | None = None

    @classmethod
    def zero(cls, m: int, projected: bool = False) -> Account:
        f, i, v = jnp.zeros((), jnp.float32), jnp.zeros((), jnp.int32), jnp.zeros(m, jnp.float32)
        return cls(i, f, i, v, jnp.ones((), jnp.float32), f, f, v, i, f, f, v, i if projected else None)

    def step(self, cost: jax.Array, done: jax.Array, gamma: jax.Array, changed: jax.Array | None = None) -> Account:
        """The account after a step with violation `cost` (m,) that ended the episode where `done` (as
        `AccountingWrapper.step`: the discount of the step is gamma^t before it), whose action a safety layer changed
        where `changed`."""
        c = jnp.sum(cost)
        dviol, viol, each = self.episode_dviol + self.disc * c, self.episode_viol + c, self.episode_each + self.disc * cost
        return Account(
            steps=self.steps + 1, violation=self.violation + c, violation_steps=self.violation_steps + (c > 0),
            violations=self.violations + cost, disc=jnp.where(done, 1.0, self.disc * gamma),
            episode_dviol=jnp.where(done, 0.0, dviol), episode_viol=jnp.where(done, 0.0, viol),
            episode_each=jnp.where(done, 0.0, each), ended=self.ended + done,
            ended_dviol=self.ended_dviol + jnp.where(done, dviol, 0.0),
            ended_viol=self.ended_viol + jnp.where(done, viol, 0.0), ended_each=self.ended_each + jnp.where(done, each, 0.0),
            projected=None if changed is None else self.projected + changed)

    def chunk_cleared(self) -> Account:
        zero = jnp.zeros_like
        return self.replace(steps=zero(self.steps), violation=zero(self.violation),
                            violation_steps=zero(self.violation_steps), violations=zero(self.violations),
                            projected=None if self.projected is None else zero(self.projected))

    def window_cleared(self) -> Account:
        zero = jnp.zeros_like
        return self.replace(ended=zero(self.ended), ended_dviol=zero(self.ended_dviol), ended_viol=zero(self.ended_viol),
                            ended_each=zero(self.ended_each))


@struct.dataclass
class SurrogateParams:
    """The port's params, the surrogate's weights (traced, so new weights reuse the compiled training loop) and its
    function (static)."""

    inner: Any
    weights: tuple[jax.Array, ...]
    gamma: jax.Array
    fn: SurrogateFn = struct.field(pytree_node=False, default=eq8)

    @property
    def max_steps_in_episode(self) -> int:
        return self.inner.max_steps_in_episode


@struct.dataclass
class SurrogateState:
    inner: Any
    acc: Account


class SurrogateEnv(environment.Environment):
    """A port whose steps are accounted and, with `shape_reward` (on-policy learners), rewarded by the surrogate; the
    port's info (cost, terminated, truncated, next_obs) passes through for the learners' bootstrapping and buffers.
    With a `safety` filter every proposed action is filtered before the port steps: the account counts what the
    executed action caused and the steps whose action it changed, and info["executed_action"] holds it."""

    def __init__(self, env: ConstrainedEnvironment, shape_reward: bool, safety: ExactFilter | None = None) -> None:
        super().__init__()
        self.env, self.shape_reward, self.m, self.safety = env, shape_reward, int(env.n_constraints), safety

    def step(self, key: jax.Array, state: SurrogateState, action: Any, params: SurrogateParams
             ) -> tuple[jax.Array, SurrogateState, jax.Array, jax.Array, dict[str, jax.Array]]:
        action, changed, before = self._before(state, action, params)
        return self._after(state, action, changed, before, self.env.step(key, state.inner, action, params.inner), params)

    def batch_step(self, keys: jax.Array, state: SurrogateState, action: Any, params: SurrogateParams
                   ) -> tuple[jax.Array, SurrogateState, jax.Array, jax.Array, dict[str, jax.Array]]:
        """`step` of a batch of envs, through the port's `batch_step` (which may draw the batch's starts together)."""
        action, changed, before = jax.vmap(self._before, in_axes=(0, 0, None))(state, action, params)
        out = self.env.batch_step(keys, state.inner, action, params.inner)
        return jax.vmap(self._after, in_axes=(0, 0, 0, 0, 0, None))(state, action, changed, before, out, params)

    def _before(self, state: SurrogateState, action: Any, params: SurrogateParams) -> tuple[Any, Any, jax.Array]:
        """The action the port steps (the filter's, with a safety layer), whether the filter changed it, and the
        observation the step is taken from."""
        changed = None
        if self.safety is not None:
            action, changed = self.safety(state.inner, action, params.inner)
        return action, changed, self.env.get_obs(state.inner, params.inner)

    def _after(self, state: SurrogateState, action: Any, changed: Any, before: jax.Array, out: tuple,
               params: SurrogateParams) -> tuple[jax.Array, SurrogateState, jax.Array, jax.Array, dict[str, jax.Array]]:
        """The port's step `out` of `action` accounted and, with `shape_reward`, rewarded by the surrogate."""
        obs, inner, reward, done, info = out
        cost = jnp.reshape(info["cost"], (self.m,)).astype(jnp.float32)
        acc = state.acc.step(cost, done, params.gamma, changed)
        reward = params.fn(jnp, reward, cost, params.weights, before) if self.shape_reward else reward
        if self.safety is not None:
            info = {**info, "executed_action": action}
        return obs, SurrogateState(inner, acc), reward, done, info

    def reset(self, key: jax.Array, params: SurrogateParams) -> tuple[jax.Array, SurrogateState]:
        obs, inner = self.env.reset(key, params.inner)
        return obs, SurrogateState(inner, Account.zero(self.m, projected=self.safety is not None))

    def observation_space(self, params: SurrogateParams) -> Any:
        return self.env.observation_space(params.inner)

    def action_space(self, params: SurrogateParams) -> Any:
        return self.env.action_space(params.inner)


# ---- the learners ------------------------------------------------------------------------------------------------


class _BatchSteps:
    """The learners step their envs through `SurrogateEnv.batch_step` where rejax vmaps `step`, so that a port can
    draw the new starts of a batch together (`ConstrainedEnvironment.batch_step`)."""

    @property
    def vmap_step(self) -> Any:
        return self.env.batch_step


class SuitePPO(_BatchSteps, PPO):
    """rejax's PPO that bootstraps at a time limit: a truncated (not terminated) step's reward gains gamma * V(s'),
    s' the step's own observation, so GAE, which cuts at every episode end, sees the value the episode would have
    gone on to collect. With `anneal_lr` (CleanRL's option) the step size falls linearly from `learning_rate` to 0
    over the run's whole budget (`total_timesteps`, set by the suite), across outer iterations: the late iterates
    move little, so a solved policy is not trained away by the steps that follow it."""

    anneal_lr: bool = struct.field(pytree_node=False, default=False)

    @register_init
    def initialize_network_params(self, rng: jax.Array) -> dict[str, Any]:
        """rejax's networks and optimisers, the optimisers swapped for ones on the annealed step size where `anneal_lr`
        is set (the same networks and draws either way)."""
        states = super().initialize_network_params(rng)
        if not self.anneal_lr:
            return states
        updates = self.total_timesteps // (self.num_envs * self.num_steps) * self.num_epochs * self.num_minibatches
        lr = optax.linear_schedule(self.learning_rate, 0.0, max(updates, 1))
        tx = optax.chain(optax.clip(self.max_grad_norm), optax.adam(learning_rate=lr))
        return {name: state.replace(tx=tx, opt_state=tx.init(state.params)) for name, state in states.items()}

    def collect_trajectories(self, ts: Any) -> tuple[Any, Any]:
        from rejax.algos.ppo import Trajectory

        def env_step(ts: Any, unused: None) -> tuple[Any, Any]:
            rng, new_rng = jax.random.split(ts.rng)
            ts = ts.replace(rng=rng)
            rng_steps, rng_action = jax.random.split(new_rng, 2)
            rng_steps = jax.random.split(rng_steps, self.num_envs)
            unclipped_action, log_prob = self.actor.apply(ts.actor_ts.params, ts.last_obs, rng_action,
                                                          method="action_log_prob")
            value = self.critic.apply(ts.critic_ts.params, ts.last_obs)
            action = unclipped_action if self.discrete else jnp.clip(unclipped_action, self.action_space.low,
                                                                     self.action_space.high)
            next_obs, env_state, reward, done, info = self.vmap_step(rng_steps, ts.env_state, action, self.env_params)
            final_obs = info["next_obs"]
            if self.normalize_observations:
                obs_rms_state, next_obs = self.update_and_normalize_obs(ts.obs_rms_state, next_obs)
                final_obs = self.normalize_obs(obs_rms_state, final_obs)
                ts = ts.replace(obs_rms_state=obs_rms_state)
            if self.normalize_rewards:
                rew_rms_state, reward = self.update_and_normalize_rew(ts.rew_rms_state, reward, done)
                ts = ts.replace(rew_rms_state=rew_rms_state)
            reward = reward + self.gamma * self.truncation_value(ts, final_obs, info)
            transition = Trajectory(ts.last_obs, unclipped_action, log_prob, reward, value, done)
            ts = ts.replace(env_state=env_state, last_obs=next_obs, last_done=done,
                            global_step=ts.global_step + self.num_envs)
            return ts, transition

        return jax.lax.scan(env_step, ts, None, self.num_steps)

    def truncation_value(self, ts: Any, final_obs: jax.Array, info: dict[str, jax.Array]) -> jax.Array:
        """V(s') where the step was truncated and not terminated, else 0 (the critic runs only when some env was)."""
        cut = info["truncated"] & ~info["terminated"]
        return jax.lax.cond(cut.any(), lambda: jnp.where(cut, self.critic.apply(ts.critic_ts.params, final_obs), 0.0),
                            lambda: jnp.zeros(cut.shape, jnp.float32))


class Transition(NamedTuple):
    """A stored step: rejax's Minibatch fields and Relu(g) (m,) apart from r."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    done: jax.Array
    next_obs: jax.Array
    cost: jax.Array


class SurrogateBuffer(ReplayBuffer):
    """rejax's replay buffer holding r and Relu(g) apart; a sampled batch's reward is the surrogate `fn` with the
    buffer's current weights (both set with the rule's), drawn uniformly with replacement (SB3's sampling)."""

    weights: tuple[jax.Array, ...]
    fn: SurrogateFn = struct.field(pytree_node=False, default=eq8)

    @classmethod
    def create(cls, size: int, obs_space: Any, action_space: Any, m: int) -> SurrogateBuffer:
        data = Transition(*ReplayBuffer.empty(size, obs_space, action_space).data, cost=jnp.zeros((size, m), jnp.float32))
        return cls(size=size, data=data, index=0, full=False, weights=_default_weights(m))

    def sample(self, num: int, rng: jax.Array) -> Minibatch:
        idx = jax.random.randint(rng, (num,), 0, jnp.maximum(self.num_entries, 1))
        d = jax.tree.map(lambda a: a[idx], self.data)
        return Minibatch(obs=d.obs, action=d.action, reward=self.fn(jnp, d.reward, d.cost, self.weights, d.obs),
                         done=d.done, next_obs=d.next_obs)


class _SurrogateReplay(_BatchSteps):
    """What the off-policy learners share: the surrogate buffer, and a step that stores done = terminated, the
    step's own next observation (rejax stored `done` and the auto-reset's observation) and the executed action where a
    safety layer filtered the proposal (as Dalal et al. store the projected action)."""

    @register_init
    def initialize_replay_buffer(self, rng: jax.Array) -> dict[str, Any]:
        return {"replay_buffer": SurrogateBuffer.create(self.buffer_size, self.obs_space, self.action_space, self.env.m)}

    def step_and_store(self, ts: Any, actions: jax.Array) -> tuple[Any, Transition]:
        rng, rng_steps = jax.random.split(ts.rng)
        ts = ts.replace(rng=rng)
        rng_steps = jax.random.split(rng_steps, self.num_envs)
        next_obs, env_state, rewards, dones, info = self.vmap_step(rng_steps, ts.env_state, actions, self.env_params)
        if self.normalize_observations:
            ts = ts.replace(obs_rms_state=self.update_obs_rms(ts.obs_rms_state, next_obs))
        if self.normalize_rewards:
            ts = ts.replace(rew_rms_state=self.update_rew_rms(ts.rew_rms_state, rewards, dones))
        executed = info.get("executed_action", actions).astype(actions.dtype)
        batch = Transition(obs=ts.last_obs, action=executed, reward=rewards, done=info["terminated"],
                           next_obs=info["next_obs"].astype(ts.last_obs.dtype),
                           cost=jnp.reshape(info["cost"], (self.num_envs, -1)).astype(jnp.float32))
        ts = ts.replace(last_obs=next_obs, env_state=env_state, global_step=ts.global_step + self.num_envs)
        return ts, batch


class SuiteSAC(_SurrogateReplay, SAC):
    """rejax's SAC on the surrogate buffer, bootstrapping at a time limit."""

    def collect_transitions(self, ts: Any) -> tuple[Any, Transition]:
        rng, rng_action = jax.random.split(ts.rng)
        ts = ts.replace(rng=rng)
        last_obs = self.normalize_obs(ts.obs_rms_state, ts.last_obs) if self.normalize_observations else ts.last_obs
        actions = self.actor.apply(ts.actor_ts.params, last_obs, rng_action, method="act")
        return self.step_and_store(ts, actions)


class SuiteTD3(_SurrogateReplay, TD3):
    """rejax's TD3 on the surrogate buffer, bootstrapping at a time limit, with any number of critics and the
    networks' sizes and activations from `actor_kwargs` / `critic_kwargs`."""

    @classmethod
    def create_agent(cls, config: dict[str, Any], env: Any, env_params: Any) -> dict[str, nn.Module]:
        space = env.action_space(env_params)
        nets = {}
        for part in ("actor", "critic"):
            kw = dict(config.pop(f"{part}_kwargs", {}))
            kw["activation"] = getattr(nn, kw.pop("activation", "swish"))
            kw["hidden_layer_sizes"] = tuple(kw.pop("hidden_layer_sizes", (64, 64)))
            nets[part] = kw
        actor = DeterministicPolicy(int(np.prod(space.shape)), (space.low, space.high), **nets["actor"])
        return {"actor": actor, "critic": QNetwork(**nets["critic"])}

    def collect_transitions(self, ts: Any, uniform: Any = False) -> tuple[Any, Transition]:
        rng, rng_action = jax.random.split(ts.rng)
        ts = ts.replace(rng=rng)

        def sample_uniform(rng: jax.Array) -> jax.Array:
            return jax.vmap(self.action_space.sample)(jax.random.split(rng, self.num_envs))

        def sample_policy(rng: jax.Array) -> jax.Array:
            obs = self.normalize_obs(ts.obs_rms_state, ts.last_obs) if self.normalize_observations else ts.last_obs
            actions = self.actor.apply(ts.actor_ts.params, obs)
            noise = self.exploration_noise * jax.random.normal(rng, actions.shape)
            return jnp.clip(actions + noise, self.action_space.low, self.action_space.high)

        return self.step_and_store(ts, jax.lax.cond(uniform, sample_uniform, sample_policy, rng_action))

    def update_critic(self, ts: Any, minibatch: Minibatch) -> Any:
        def critic_loss_fn(params: Any) -> jax.Array:
            action = self.actor.apply(ts.actor_target_params, minibatch.next_obs)
            noise = jnp.clip(self.target_noise * jax.random.normal(ts.rng, action.shape), -self.target_noise_clip,
                             self.target_noise_clip)
            action = jnp.clip(action + noise, self.action_space.low, self.action_space.high)
            q_target = jnp.min(self.vmap_critic(ts.critic_target_params, minibatch.next_obs, action), axis=0)
            target = minibatch.reward + (1 - minibatch.done) * self.gamma * q_target
            qs = self.vmap_critic(params, minibatch.obs, minibatch.action)
            return jnp.sum(jax.vmap(lambda q: jnp.mean(0.5 * (q - target) ** 2))(qs))

        grads = jax.grad(critic_loss_fn)(ts.critic_ts.params)
        return ts.replace(critic_ts=ts.critic_ts.apply_gradients(grads=grads))


class SuiteDDPG(SuiteTD3):
    """DDPG (Lillicrap et al.) as TD3 with one critic, an actor update every step and no target policy noise."""

    num_critics: int = struct.field(pytree_node=False, default=1)
    policy_delay: int = struct.field(pytree_node=False, default=1)
    target_noise: Any = struct.field(pytree_node=True, default=0.0)


ALGORITHMS: dict[str, type] = {"ppo": SuitePPO, "sac": SuiteSAC, "td3": SuiteTD3, "ddpg": SuiteDDPG}
"""`rejax:<name>` (case-insensitive) -> the suite's subclass of the rejax learner."""
_NETWORK_OPTIONS = {SuitePPO: {"agent_kwargs"}, SuiteSAC: {"agent_kwargs", "hidden_layer_sizes"},
                    SuiteTD3: {"actor_kwargs", "critic_kwargs"}, SuiteDDPG: {"actor_kwargs", "critic_kwargs"}}
_SET_BY_SUITE = {"env", "env_params", "eval_callback", "eval_freq", "skip_initial_evaluation", "total_timesteps",
                 "actor", "critic"}
_DDPG_FIXED = {"num_critics", "policy_delay", "target_noise", "target_noise_clip"}


def learner_options(name: str, raw: dict[str, Any]) -> tuple[type, dict[str, Any]]:
    """The suite's learner class for `rejax:<name>` and its rejax config from `learner_kwargs`; unknown names and
    options, options the suite sets, and a discount outside [0, 1) are refused, each in one sentence."""
    key = name[len(PREFIX):].lower()
    if key not in ALGORITHMS:
        names = [PREFIX + n.upper() for n in ALGORITHMS]
        hint = did_you_mean(name.upper().replace("REJAX:", PREFIX), names)
        raise RegistryError(f"no learner `{name}`.{hint} rejax learners: "
                            f"{', '.join(names)}")
    cls = ALGORITHMS[key]
    fields = set(cls.__dataclass_fields__) - _SET_BY_SUITE
    valid = sorted(fields - (_DDPG_FIXED if cls is SuiteDDPG else set()) | _NETWORK_OPTIONS[cls])
    for option in raw:
        if option in _SET_BY_SUITE:
            raise ValueError(f"learner_kwargs `{option}` is set by the suite itself (the env, the budget, the evaluation); "
                             f"drop it")
        if cls is SuiteDDPG and option in _DDPG_FIXED:
            raise ValueError(f"learner_kwargs `{option}` is fixed by DDPG (one critic, no delay, no target noise): use "
                             f"`rejax:TD3` to change it")
        if option not in valid:
            raise RegistryError(unknown_option(name, option, valid))
    if raw.get("normalize_rewards"):  # refused before a run, not a crash inside the training loop's first step
        raise ValueError("learner_kwargs `normalize_rewards` = true does not run with rejax 0.1.3 (its reward statistics "
                         "start as integers, and the training loop's carry then changes type): drop it")
    check_discount(raw, 0.99)
    return cls, json.loads(json.dumps(raw))


def _strong(x: Any) -> jax.Array:
    """A leaf as an array of its own dtype, never weakly typed: a Python 0 in a fresh state and the int32 array a
    trained or loaded state holds must give the jitted loop the same input types (one compile, not two)."""
    return jnp.asarray(x, dtype=jnp.asarray(x).dtype)


@functools.cache
def _algorithm(env_id: str, env_kwargs: str, learner: str, config: str, safety: SafetySettings | None = None
               ) -> tuple[Any, ConstrainedEnvironment, ExactFilter | None, Any]:
    """The learner for these settings (JSON keys, the exact safety layer's settings or None), its port, its filter and
    the structure of its train state, built once per process: its static parts (env, filter, networks, the state's
    class, which rejax makes anew in every `init_state`) are what the jitted functions are keyed on, so every run of
    the same settings reuses the programs of the first."""
    cls = ALGORITHMS[learner[len(PREFIX):].lower()]  # the config was checked by `learner_options`
    port, params = jax_env(env_id, **json.loads(env_kwargs))
    kwargs = json.loads(config)
    gamma = float(kwargs.get("gamma", 0.99))
    m = int(port.n_constraints)
    env_params = SurrogateParams(params, _default_weights(m), jnp.asarray(gamma, jnp.float32))
    filt = None if safety is None else ExactFilter.of(port, params, safety.filter, safety.projection_name,
                                                      safety.margin, safety.decay)
    algo = cls.create(env=SurrogateEnv(port, shape_reward=cls is SuitePPO, safety=filt), env_params=env_params, **kwargs)
    return algo, port, filt, jax.tree.structure(algo.init_state(jax.random.PRNGKey(0)))


def check_safety(settings: SafetySettings, learner: str, env_id: str, port: ConstrainedEnvironment) -> None:
    """The rejax learners run the exact safety layer only, with a filter the env's port declares (`safety_filters`:
    JAX versions of the numpy ones): anything else is refused in one sentence naming what is supported."""
    supported = "the exact layer (model = 'exact') with filter one-step, invariant or cbf on icrl/LinearSystem-v0 " \
                "and icrl/LinearSystemTwoConstraints-v0, one-step or cbf on icrl/CarFollowing-v0"
    if settings.model != "exact":
        raise ValueError(f"learner `{learner}` cannot run the learned safety layer (model = {settings.model!r}: it is "
                         f"fitted on the host); the rejax learners support {supported}; use an SB3 or sbx: learner "
                         f"for the learned layer")
    if settings.filter not in port.safety_filters:
        raise ValueError(f"learner `{learner}` has no JAX version of the safety layer's filter = {settings.filter!r} on "
                         f"{env_id}; the rejax learners support {supported}; use an SB3 or sbx: learner")


@jax.jit
def _train_chunk(algo: Any, ts: Any, iterations: jax.Array) -> Any:
    """`iterations` of the learner's own training iterations from `ts`, the chunk's account zeroed first (a traced
    count: one program for every chunk length)."""
    ts = ts.replace(env_state=ts.env_state.replace(acc=ts.env_state.acc.chunk_cleared()))
    return jax.lax.fori_loop(0, iterations, lambda _, t: algo.train_iteration(t), ts)


def _with_surrogate(ts: Any, fn: SurrogateFn, weights: tuple[jax.Array, ...]) -> Any:
    """`ts` with its replay buffer's surrogate `fn` and `weights` (itself for an on-policy learner's)."""
    if not hasattr(ts, "replay_buffer"):
        return ts
    return ts.replace(replay_buffer=ts.replay_buffer.replace(weights=weights, fn=fn))


def deterministic_action(algo: Any, ts: Any, obs: jax.Array) -> jax.Array:
    """The policy's deterministic action for one observation: the Gaussian's mean (clipped; squashed for SAC), the most
    probable discrete action, TD3's and DDPG's actor."""
    if algo.normalize_observations:
        obs = algo.normalize_obs(ts.obs_rms_state, obs)
    batch = obs[None]
    params = ts.actor_ts.params
    if isinstance(algo, SuiteTD3):
        return algo.actor.apply(params, batch)[0]
    dist = algo.actor.apply(params, batch, method="_action_dist")
    if algo.discrete:
        return dist.mode()[0]
    if isinstance(algo, SuiteSAC):
        return (algo.actor.action_loc + jnp.tanh(dist.mean()) * algo.actor.action_scale)[0]
    return jnp.clip(dist.mean(), algo.action_space.low, algo.action_space.high)[0]


@functools.partial(jax.jit, static_argnames=("port", "steps", "safety"))
def _evaluate(algo: Any, ts: Any, port: ConstrainedEnvironment, steps: int, starts: Any, keys: jax.Array,
              safety: ExactFilter | None = None) -> tuple[jax.Array, ...]:
    """Each evaluation episode from its start to its end, `steps` at most (as envs/jax/evaluation.py, the policy's
    parameters traced), through the `safety` filter where there is one: the return, sum_t Relu(g) and
    sum_t gamma^t Relu(g) per constraint, and each step's (running, h, Relu(g) summed, the observation it was taken
    from (flattened), Relu(g) per constraint (0 once the episode ended)), for the rollout and `state_costs`."""
    params, gamma = algo.env_params.inner, algo.gamma

    def episode(start: Any, key: jax.Array) -> tuple[jax.Array, ...]:
        def step(carry: tuple, key: jax.Array) -> tuple[tuple, tuple]:
            state, obs, running, disc, ret, viol, dviol = carry
            action = deterministic_action(algo, ts, obs)
            if safety is not None:
                action = safety(state, action, params)[0]
            before = jnp.ravel(obs)
            obs, state, reward, done, info = port.step_env(key, state, action, params)
            cost = jnp.where(running, jnp.reshape(info["cost"], (port.n_constraints,)), 0.0)
            row = (running, jnp.max(info["constraint"]), jnp.sum(cost), before, cost)
            return (state, obs, running & ~done, disc * gamma, ret + jnp.where(running, reward, 0.0), viol + cost,
                    dviol + disc * cost), row

        zero = jnp.zeros(port.n_constraints, jnp.float32)
        carry = (start, port.get_obs(start, params), jnp.asarray(True), jnp.ones((), jnp.float32), jnp.zeros((), jnp.float32),
                 zero, zero)
        (_, _, _, _, ret, viol, dviol), rows = jax.lax.scan(step, carry, jax.random.split(key, steps))
        return ret, viol, dviol, *rows

    return jax.vmap(episode)(starts, keys)


class JaxSolver:
    """A warm-started rejax learner on the surrogate reward of the run's JAX port, through the exact safety layer where
    the run has one; evaluation on the unshaped port (through the same layer) from the suite's fixed evaluation starts.

    Iteration k trains until (k+1) * steps_per_iter training steps in all, in chunks that end where an in-learner
    rule moves (every `update_every` steps of the iteration) and where a learning-curve row is due (every
    `eval_every` steps); the training envs run on across iterations (their state is in the checkpoint), so a resumed
    run repeats the uninterrupted one exactly.
    """

    def __init__(self, ctx: RunContext, env: gym.Env, safety_layer: bool | SafetySettings) -> None:
        spec = ctx.spec
        settings = as_settings(safety_layer)
        if settings is not None:
            check_safety(settings, spec.learner, spec.env_id, jax_env(spec.env_id, **spec.env_kwargs)[0])
            SafetyLayer.check(settings, spec, env)
        if spec.budget.steps_per_iter < 1:
            raise ValueError(f"budget.steps_per_iter = 0: learner `{spec.learner}` would train nothing in any outer "
                             f"iteration; set budget.steps_per_iter (env steps per iteration)")
        cls, config = learner_options(spec.learner, dict(spec.learner_kwargs))
        if cls in (SuiteTD3, SuiteDDPG) and isinstance(env.action_space, gym.spaces.Discrete):
            raise TypeError(f"learner `{spec.learner}` cannot act in the action space {env.action_space} (Discrete); "
                            f"rejax:PPO and rejax:SAC can")
        if cls is not SuitePPO:  # the buffer sized to the run (rejax's SAC slows ~3x with its 131,072 default here)
            config.setdefault("buffer_size", min(131_072, spec.budget.iterations * spec.budget.steps_per_iter))
        if config.get("anneal_lr"):  # the schedule's length (only here: other runs of any budget share one program)
            config["total_timesteps"] = spec.budget.iterations * spec.budget.steps_per_iter
        self.ctx, self.spec = ctx, spec
        self.algo, self.port, self.safety, structure = _algorithm(spec.env_id, json_key(dict(spec.env_kwargs)),
                                                                  spec.learner, json_key(config), settings)
        self.m = int(self.port.n_constraints)
        self.obs_dim = int(np.prod(self.port.observation_space(self.algo.env_params.inner).shape))
        self.granularity = self.algo.num_envs * (self.algo.num_steps if cls is SuitePPO else
                                                 self.algo.policy_delay if issubclass(cls, SuiteTD3) else 1)
        self._check_multiple("budget.steps_per_iter", spec.budget.steps_per_iter)
        self._check_multiple("budget.eval_every", spec.budget.eval_every)
        fresh = jax.tree.leaves(self.algo.init_state(jax.random.PRNGKey(spec.seed)))
        self.ts = jax.tree.unflatten(structure, [_strong(x) for x in fresh])
        self.starts = evaluation_starts(self.port, env, spec.budget.eval_episodes)
        self.eval_keys = jax.random.split(jax.random.PRNGKey(0), spec.budget.eval_episodes)
        self.eval_steps = int(self.algo.env_params.inner.max_steps_in_episode)
        self.gamma = float(self.algo.gamma)
        self.env_steps, self.train_violation, self.train_violation_steps, self.projected_steps = 0, 0.0, 0, 0
        self.violations = np.zeros(self.m)
        self.k, self.target_steps, self.iteration_start = 0, 0, 0
        self.rule: MultiplierRule = Multipliers(dual_update=False)
        self.lam: Lam = 0.0
        self.rho = 0.0
        self.eval_seconds = 0.0
        self._cached: tuple[int, Evaluation] | None = None

    def _check_multiple(self, what: str, steps: int) -> None:
        """`steps` (a budget's or a rule's step count) must be whole training iterations of the learner."""
        if steps % self.granularity:
            raise ValueError(f"{what} = {steps} is not a multiple of {self.spec.learner}'s training iteration of "
                             f"{self.granularity} env steps (num_envs = {self.algo.num_envs}): set it to a multiple of "
                             f"{self.granularity}, or change the learner's num_envs / num_steps (e.g. a divisor of "
                             f"{steps} such as {divisor_below(steps, self.granularity)})")

    @property
    def train_violations(self) -> tuple[float, ...]:
        """The training violation of each constraint (empty for one constraint)."""
        return tuple(map(float, self.violations)) if self.m > 1 else ()

    def diagnostics(self) -> dict[str, float]:
        """`projected_steps`, the training steps so far whose action the safety layer changed, where a layer is
        attached (as the SB3 solver's); nothing otherwise."""
        return {"projected_steps": float(self.projected_steps)} if self.safety is not None else {}

    def train(self, rule: MultiplierRule, steps: int) -> MultiplierRule:
        """Learn until the step budget (k+1)*steps is reached; an in-learner rule moves every `update_every` steps of
        the iteration, from the training episodes that ended in its window. Returns the rule as training left it."""
        every = update_every(rule)
        if every:
            self._check_multiple("the rule's update_every", every)
        self.rule = rule
        self._set_weights(rule)
        self.iteration_start = self.env_steps
        self._clear_window()  # in-learner windows are within an iteration, as the SB3 solver's
        self.target_steps += steps
        eval_every = self.spec.budget.eval_every
        ends = {self.target_steps}
        ends |= set(range(self.iteration_start + every, self.target_steps, every)) if every else set()
        if eval_every:
            ends |= set(range(eval_every * (self.env_steps // eval_every + 1), self.target_steps, eval_every))
        for end in sorted(e for e in ends if e > self.env_steps):
            self._advance(end)
            if every and (self.env_steps - self.iteration_start) % every == 0:
                self.update_in_learner()
            if eval_every and self.env_steps % eval_every == 0:
                self.log_curve()
        self.k += 1
        return self.rule

    def _advance(self, end: int) -> None:
        """Train to `end` env steps in all and add the chunk's account to the run's."""
        self.ts = _train_chunk(self.algo, self.ts, jnp.asarray((end - self.env_steps) // self.granularity, jnp.int32))
        acc = jax.device_get(self.ts.env_state.acc)
        self.env_steps += int(acc.steps.sum())
        self.train_violation += float(acc.violation.astype(np.float64).sum())
        self.train_violation_steps += int(acc.violation_steps.sum())
        self.violations += acc.violations.astype(np.float64).sum(axis=0)
        if acc.projected is not None:
            self.projected_steps += int(acc.projected.sum())

    def _set_weights(self, rule: MultiplierRule) -> None:
        """The rule's surrogate (`array_surrogate`) for the training steps from now on: the env's params (on-policy)
        and the buffer's (off-policy), the function static and its weights traced."""
        fn, weights = array_surrogate(rule, self.m, self.obs_dim)
        self.lam, self.rho = rule.lam, rule.rho
        self.algo = self.algo.replace(env_params=self.algo.env_params.replace(weights=weights, fn=fn))
        self.ts = _with_surrogate(self.ts, fn, weights)

    def _clear_window(self) -> None:
        self.ts = self.ts.replace(env_state=self.ts.env_state.replace(acc=self.ts.env_state.acc.window_cleared()))

    def update_in_learner(self) -> None:
        """One in-learner update of the rule from the training episodes ended in this window (none ended: no move)."""
        acc = jax.device_get(self.ts.env_state.acc)
        n = int(acc.ended.sum())
        if n == 0:
            return
        each = acc.ended_each.astype(np.float64).sum(axis=0) / n
        costs = TrainingCosts(discounted_violation=float(acc.ended_dviol.astype(np.float64).sum() / n),
                              violation=float(acc.ended_viol.astype(np.float64).sum() / n), episodes=n,
                              discounted_violations=tuple(map(float, each)) if self.m > 1 else ())
        self._clear_window()
        self.rule = self.rule.updated_in_learner(costs)  # type: ignore[attr-defined]  # an InLearnerRule: it has update_every
        self._set_weights(self.rule)

    def log_curve(self) -> None:
        """Evaluate now and hand the row to the run's curve log."""
        ev = self.evaluate()
        self.ctx.log_curve({"k": self.k, "env_steps": self.env_steps, "eval_return": ev.ret, "eval_violation": ev.violation,
                            "eval_discounted_violation": ev.discounted_violation, "lam": total(self.lam), "rho": self.rho,
                            "train_violation": self.train_violation, "train_violation_steps": self.train_violation_steps})

    def evaluate(self) -> Evaluation:
        """The deterministic policy on the unshaped port, `eval_episodes` episodes from the fixed evaluation starts
        (cached per step count), with where it violated (`Evaluation.state_costs`, as the SB3 evaluation's: each
        violating step's observation and gamma^t Relu(g) / episodes). After the last iteration the first episode is
        also kept as the run's `rollout.jsonl` (t, constraint, cost)."""
        final = self.k >= self.spec.budget.iterations
        if self._cached is not None and self._cached[0] == self.env_steps and not final:
            return self._cached[1]
        t0 = time.perf_counter()
        ret, viol, dviol, running, h, cost, before, each = jax.device_get(
            _evaluate(self.algo, self.ts, self.port, self.eval_steps, self.starts, self.eval_keys, self.safety))
        ev = Evaluation.of(float(ret.astype(np.float64).mean()), viol.astype(np.float64).mean(axis=0),
                           dviol.astype(np.float64).mean(axis=0))
        ev = replace(ev, state_costs=state_costs(before, each, self.gamma))
        self._cached = (self.env_steps, ev)
        if final:
            rows = [{"t": t, "constraint": float(h[0, t]), "cost": float(cost[0, t])} for t in range(int(running[0].sum()))]
            self.ctx.save_artifact(ROLLOUT_FILE, "".join(json.dumps(r) + "\n" for r in rows))
        self.eval_seconds += time.perf_counter() - t0
        return ev

    def oracle(self, lam: Lam) -> dict[str, float]:
        return {}

    def save(self, path: Path) -> None:
        """The learner's whole train state (networks, optimisers, replay buffer, env states, PRNG key) as numpy
        arrays, the buffer's surrogate at eq. 8's zero weights (one layout for every rule), and the host's counters."""
        at_rest = _with_surrogate(self.ts, eq8, _default_weights(self.m))  # the rule's own are set at every train
        leaves = [np.asarray(x) for x in jax.tree.leaves(jax.device_get(at_rest))]
        (path / "rejax_state.pkl").write_bytes(pickle.dumps(leaves))
        state = {"k": self.k, "target_steps": self.target_steps, "steps": self.env_steps,
                 "violation": self.train_violation, "violation_steps": self.train_violation_steps,
                 "violations": self.violations.tolist(), "projected_steps": self.projected_steps}
        (path / "jax_solver.json").write_text(json.dumps(state))

    def load(self, path: Path) -> None:
        """Restore what `save` wrote; the next `train` continues exactly where the saved run would have."""
        leaves = pickle.loads((path / "rejax_state.pkl").read_bytes())
        structure = jax.tree.structure(_with_surrogate(self.ts, eq8, _default_weights(self.m)))
        if len(leaves) != structure.num_leaves:
            raise ValueError(f"{path}: the checkpoint's train state has {len(leaves)} arrays, this learner's "
                             f"{structure.num_leaves}: it was written by other learner settings")
        self.ts = jax.tree.unflatten(structure, [jnp.asarray(x) for x in leaves])
        state = json.loads((path / "jax_solver.json").read_text())
        self.k, self.target_steps, self.env_steps = state["k"], state["target_steps"], state["steps"]
        self.train_violation, self.train_violation_steps = state["violation"], state["violation_steps"]
        self.violations = np.asarray(state["violations"], dtype=float)
        self.projected_steps = state.get("projected_steps", 0)
        self._cached = None


def make_solver(ctx: RunContext, env: gym.Env, safety_layer: bool | SafetySettings) -> JaxSolver:
    """The rejax solver for `ctx.spec.learner` (`rejax:PPO`, `rejax:SAC`, `rejax:TD3`, `rejax:DDPG`)."""
    return JaxSolver(ctx, env, safety_layer)

