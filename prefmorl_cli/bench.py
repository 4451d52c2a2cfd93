"""Benchmarks that print their figures (speed targets are checked here, never in unit tests)."""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from prefmorl_cli.agents.dqn import DQN
from prefmorl_cli.agents.numpy_ensemble import QEnsemble
from prefmorl_cli.agents.replay_buffer import ReplayBuffer
from prefmorl_cli.config import DQNConfig, TrainConfig, to_dict
from prefmorl_cli.envs import ENV_ID, SCALAR_ENV_ID, DeliveryVectorEnv, EfficientDelivery
from prefmorl_cli.envs.delivery import EnvConfig
from prefmorl_cli.experiment import runner
from prefmorl_cli.preference import weight_learner
from prefmorl_cli.preference.trajectory_buffer import TrajectoryBuffer
from prefmorl_cli.preference.weight_learner import WeightLearner
from prefmorl_cli.training import loop
from prefmorl_cli.training.evaluation import EvalSummary, Policy, evaluate
from prefmorl_cli.training.loop import train


@dataclass(frozen=True)
class EnvBenchResult:
    name: str
    num_envs: int
    steps: int
    seconds: float

    @property
    def steps_per_second(self) -> float:
        return self.steps / self.seconds


def _time_single(env: gym.Env, steps: int, seed: int) -> float:
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, 4, size=steps)
    env.reset(seed=seed)
    start = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(int(a))
        if terminated or truncated:
            env.reset()
    return time.perf_counter() - start


def _time_vector(num_envs: int, steps: int, seed: int) -> float:
    rng = np.random.default_rng(seed)
    venv = DeliveryVectorEnv(num_envs)  # Gymnasium's default NEXT_STEP autoreset
    venv.reset(seed=seed)
    batches = max(steps // num_envs, 1)
    actions = rng.integers(0, 4, size=(batches, num_envs))
    start = time.perf_counter()
    for row in actions:
        venv.step(row)
    return time.perf_counter() - start


def bench_env(steps: int = 200_000, seed: int = 0, repeats: int = 3) -> list[EnvBenchResult]:
    """Random-action env steps per second: the single env (made and unwrapped) and the batched env.

    Each figure is the best of `repeats` timings, as `timeit` reports, so that another process
    briefly taking the core does not count against the env.
    """

    def best(time_once) -> float:
        return min(time_once() for _ in range(repeats))

    results = [
        EnvBenchResult(
            "gymnasium.make (default wrappers)",
            1,
            steps,
            best(lambda: _time_single(gym.make(ENV_ID), steps, seed)),
        ),
        EnvBenchResult(
            "EfficientDelivery (unwrapped)",
            1,
            steps,
            best(lambda: _time_single(EfficientDelivery(), steps, seed)),
        ),
    ]
    for n in (1, 64, 1024):
        vector_steps = steps if n > 1 else steps // 10  # N = 1 is all overhead: a tenth says as much
        total = max(vector_steps // n, 1) * n
        results.append(
            EnvBenchResult("DeliveryVectorEnv", n, total, best(lambda n=n, t=total: _time_vector(n, t, seed)))
        )
    return results


@dataclass(frozen=True)
class LibraryBenchResult:
    """One trainer's run on a budget of env steps and its greedy score on the shared evaluation seeds."""

    name: str
    steps: int
    """Env steps trained on."""
    seconds: float
    """Wall time of training alone (the shared evaluation is not counted)."""
    evaluation: EvalSummary

    @property
    def steps_per_second(self) -> float:
        return self.steps / self.seconds

    @property
    def deliveries(self) -> float:
        """Mean greedy deliveries per evaluation episode."""
        return self.evaluation.deliveries

    def to_dict(self) -> dict[str, float | int | str]:
        return {
            "name": self.name,
            "steps": self.steps,
            "seconds": self.seconds,
            "steps_per_second": self.steps_per_second,
            **self.evaluation.to_dict(),
        }


def sb3_dqn_kwargs(config: DQNConfig) -> dict[str, Any]:
    """Stable-Baselines3 `DQN` arguments as close as SB3 allows to prefmorl's `DQNConfig`.

    Matched: gamma, learning rate (Adam, eps 1e-8), batch size, buffer size, learning_starts, one
    gradient step per `train_freq` env steps, the epsilon schedule (start, end, fraction of the
    run), the gradient-norm clip, tau, the hidden layers (ReLU MLP) and the Huber loss (SB3's own).
    SB3 counts its target update interval in env steps where prefmorl counts gradient steps, so it
    is `target_update_interval * train_freq`. Timeouts are not bootstrapped, as prefmorl's default.
    Different by design of SB3: no Double DQN, one env instead of a batch, and purely random
    actions before `learning_starts` (prefmorl already follows its epsilon schedule there).
    """
    return {
        "gamma": config.gamma,
        "learning_rate": config.learning_rate,
        "batch_size": config.batch_size,
        "buffer_size": config.buffer_size,
        "learning_starts": config.learning_starts,
        "train_freq": config.train_freq,
        "gradient_steps": 1,
        "target_update_interval": config.target_update_interval * config.train_freq,
        "tau": config.tau,
        "exploration_initial_eps": config.epsilon_start,
        "exploration_final_eps": config.epsilon_end,
        "exploration_fraction": config.exploration_fraction,
        "max_grad_norm": config.max_grad_norm,
        "replay_buffer_kwargs": {"handle_timeout_termination": config.bootstrap_on_truncation},
        "policy_kwargs": {
            "net_arch": list(config.hidden),
            "activation_fn": torch.nn.ReLU,
            "optimizer_kwargs": {"eps": 1e-8},
        },
    }


def train_sb3_dqn(
    steps: int, seed: int, config: DQNConfig | None = None, env_config: EnvConfig | None = None
) -> tuple[Policy, float]:
    """Train SB3's DQN on the delivery-only reward; its greedy policy over (N, 10) obs and the seconds."""
    from stable_baselines3 import DQN as SB3DQN  # an optional extra: imported only when asked for

    config = DQNConfig() if config is None else config
    constants = asdict(EnvConfig() if env_config is None else env_config)
    # Delivery only, the reward prefmorl's dqn method trains on.
    env = gym.make(SCALAR_ENV_ID, weights=(1.0,), objectives=(0,), **constants)
    model = SB3DQN("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **sb3_dqn_kwargs(config))
    start = time.perf_counter()
    model.learn(total_timesteps=steps)
    seconds = time.perf_counter() - start

    def greedy(obs: np.ndarray) -> np.ndarray:
        actions, _ = model.predict(np.asarray(obs, dtype=np.float32), deterministic=True)
        return np.asarray(actions, dtype=np.int64).reshape(-1)

    return greedy, seconds


def bench_sb3(
    *, steps: int, seed: int, eval_episodes: int = 100, eval_seed: int = 1_000_000, threads: int | None = 1
) -> list[LibraryBenchResult]:
    """Stable-Baselines3's DQN and prefmorl's dqn method on the same env-step budget and seed.

    Both train on the delivery reward alone with the hyper-parameters of `DQNConfig()` (see
    `sb3_dqn_kwargs` for how SB3's are matched) and are scored by prefmorl's greedy `evaluate` on the
    same `eval_episodes` seeded episodes. prefmorl's own periodic evaluation is reduced to one
    single-episode pass so that its wall time, like SB3's, is training. `threads` torch threads
    (None leaves torch's setting) for both: on networks this small more threads mostly contend.
    """
    previous = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        sb3_policy, sb3_seconds = train_sb3_dqn(steps, seed)
        config = TrainConfig(method="dqn", total_steps=steps, seed=seed, eval_every=steps, eval_episodes=1)
        start = time.perf_counter()
        ours = train(config)
        ours_seconds = time.perf_counter() - start
    finally:
        torch.set_num_threads(previous)
    env = EnvConfig()
    return [
        LibraryBenchResult(
            "stable-baselines3 DQN", steps, sb3_seconds, evaluate(sb3_policy, env, eval_episodes, eval_seed)
        ),
        LibraryBenchResult(
            "prefmorl dqn", steps, ours_seconds, evaluate(ours.agent.greedy, env, eval_episodes, eval_seed)
        ),
    ]


# -- Lunar Lander at the RL Baselines3 Zoo's settings -----------------------------------------------

#: The RL Baselines3 Zoo's DQN for LunarLander as SB3 takes it: github.com/DLR-RM/rl-baselines3-zoo,
#: hyperparams/dqn.yml, entry `LunarLander-v3` (lines 58-71 at commit 22e3ff2450fd9203...), without
#: its n_timesteps (1e5, the budget) and policy (MlpPolicy). sweeps/mo-lunar-lander.toml maps it onto
#: prefmorl's settings and says where each maps differently (`zoo_lunar_lander_config`).
ZOO_LUNAR_LANDER_DQN: dict[str, Any] = {
    "learning_rate": 6.3e-4,
    "batch_size": 128,
    "buffer_size": 50_000,
    "learning_starts": 0,
    "gamma": 0.99,
    "target_update_interval": 250,
    "train_freq": 4,
    "gradient_steps": -1,
    "exploration_fraction": 0.12,
    "exploration_final_eps": 0.1,
    "policy_kwargs": {"net_arch": [256, 256]},
}
#: The Zoo's mapping onto prefmorl's DQN: the settings of sweeps/mo-lunar-lander.toml's [base].
ZOO_LUNAR_LANDER_SETTINGS: dict[str, Any] = {
    "num_envs": 1,
    "dqn.gamma": 0.99,
    "dqn.hidden": (256, 256),
    "dqn.learning_rate": 6.3e-4,
    "dqn.batch_size": 128,
    "dqn.buffer_size": 50_000,
    "dqn.learning_starts": 128,
    "dqn.train_freq": 1,
    "dqn.target_update_interval": 250,
    "dqn.tau": 1.0,
    "dqn.double_dqn": False,
    "dqn.max_grad_norm": 10.0,
    "dqn.epsilon_start": 1.0,
    "dqn.exploration_fraction": 0.12,
    "dqn.epsilon_end": 0.1,
    "dqn.bootstrap_on_truncation": True,
}
LUNAR_LANDER_ID = "mo-lunar-lander-v3"


def zoo_lunar_lander_config(steps: int, seed: int = 0, method: str = "expert") -> TrainConfig:
    """prefmorl's run at the Zoo's settings (`expert`: Gymnasium's weighting (1, 1, 0.3, 0.03)), with
    one 1-episode evaluation at the end so that its wall time is training; the paper's W, as
    sweeps/mo-lunar-lander.toml's rows have it."""
    from prefmorl_cli.config import PAPER_LEARNER, TaskConfig, with_settings
    from prefmorl_cli.tasks import resolve

    base = TrainConfig(
        method=method,  # type: ignore[arg-type]
        seed=seed,
        total_steps=steps,
        eval_every=steps,
        eval_episodes=1,
        expert_weights=(1.0, 1.0, 0.3, 0.03),
        task=TaskConfig(name="gym", env_id=LUNAR_LANDER_ID),
    )
    return resolve(with_settings(base, {**PAPER_LEARNER, **ZOO_LUNAR_LANDER_SETTINGS}))


@dataclass(frozen=True)
class SpeedResult:
    """One training job's speed: `seeds` runs of `steps` env steps each, in one process."""

    name: str
    seeds: int
    steps: int
    seconds: float
    """Wall time of the job."""
    cpu_seconds: float
    """CPU time of the job's process (user + system): the core time it took whatever else ran."""

    @property
    def steps_per_second(self) -> float:
        return self.seeds * self.steps / self.seconds

    @property
    def steps_per_cpu_second(self) -> float:
        """Env steps per second of one core: the job's env steps over its CPU time."""
        return self.seeds * self.steps / self.cpu_seconds


def _time_lunar_lander(job: dict[str, Any]) -> dict[str, float]:
    """Run one `bench_lunar_lander` job in this (fresh, one-thread) process; its wall and CPU time."""
    runner.training_process()
    steps, seeds = int(job["steps"]), [int(s) for s in job["seeds"]]
    if job["trainer"] == "sb3":
        from stable_baselines3 import DQN as SB3DQN  # an optional extra: imported only when asked for

        models = [
            SB3DQN("MlpPolicy", gym.make("LunarLander-v3"), seed=seed, device="cpu", **ZOO_LUNAR_LANDER_DQN)
            for seed in seeds
        ]
        start, cpu = time.perf_counter(), time.process_time()
        for model in models:
            model.learn(total_timesteps=steps)
    else:
        configs = [zoo_lunar_lander_config(steps, seed, job["trainer"]) for seed in seeds]
        start, cpu = time.perf_counter(), time.process_time()
        loop.train_together(configs)
    return {"seconds": time.perf_counter() - start, "cpu_seconds": time.process_time() - cpu}


class BenchProcessFailed(RuntimeError):
    """A benchmark job's process exited with an error; `last` holds its last line of stderr."""

    def __init__(self, last: list[str]) -> None:
        super().__init__("; ".join(last))
        self.last = last


def in_fresh_process(job: str, payload: dict[str, Any]) -> dict[str, Any]:
    """Run benchmark job `job` (`python -m prefmorl_cli.bench JOB`, the payload as JSON on stdin) in a
    fresh process, so that its timings and peak memory are its own; the JSON of its last stdout line."""
    import json
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-m", "prefmorl_cli.bench", job],
        input=json.dumps(payload).encode(),
        capture_output=True,
        check=False,
    )
    if done.returncode != 0:
        raise BenchProcessFailed(done.stderr.decode().strip().splitlines()[-1:])
    return json.loads(done.stdout.decode().strip().splitlines()[-1])


def bench_lunar_lander(steps: int = 20_000, members: int = 5, seed: int = 0) -> list[SpeedResult]:
    """Env steps/s per core of SB3's DQN with the Zoo's LunarLander config and of prefmorl at the same
    settings (one seed, and `members` seeds trained together as a sweep trains them), each job in a
    fresh one-thread process as a sweep worker runs."""

    cases = [
        ("stable-baselines3 DQN (Zoo config), LunarLander-v3", "sb3", [seed]),
        ("prefmorl expert, 1 seed", "expert", [seed]),
        (f"prefmorl expert, {members} seeds together", "expert", [seed + i for i in range(members)]),
        (f"prefmorl pmorl, {members} seeds together", "pmorl", [seed + i for i in range(members)]),
    ]
    results = []
    for name, trainer, seeds in cases:
        payload = {"trainer": trainer, "seeds": seeds, "steps": steps}
        try:
            timing = in_fresh_process("lunar-lander", payload)
        except BenchProcessFailed as failed:
            if any("stable_baselines3" in line for line in failed.last):
                raise ImportError("stable_baselines3") from None
            raise RuntimeError(f"bench lunar lander {name!r} failed: {failed.last}") from None
        results.append(SpeedResult(name, len(seeds), steps, timing["seconds"], timing["cpu_seconds"]))
    return results


# -- wrapping the training code's calls -------------------------------------------------------------

Wrap = Callable[[Callable[..., Any]], Callable[..., Any]]
"""Turns a function into the one that stands in for it inside a `wrapped` block."""


@contextmanager
def wrapped(calls: Sequence[tuple[Any, Callable[..., Any], Wrap]]) -> Iterator[None]:
    """Inside the block, `owner.<function's name>` is `wrap(function)` for every (owner, function, wrap).

    `owner` is where the training code looks the function up: a class for a method, the calling
    module for a function it imported. The functions are given as objects, not names, so that a
    renamed one fails where the bench names it; and the owner must hold that very function under its
    own name (possibly wrapped by an enclosing block), else AttributeError: a function the training
    code reaches some other way would silently never be timed or counted.
    """
    patched: list[tuple[Any, str, Any]] = []
    try:
        for owner, function, wrap in calls:
            name = function.__name__
            current = vars(owner).get(name)
            if not _reaches(current, function):
                raise AttributeError(
                    f"{getattr(owner, '__name__', owner)!s} has no {name} that is {function.__qualname__}"
                )
            setattr(owner, name, functools.wraps(function)(wrap(current)))
            patched.append((owner, name, current))
        yield
    finally:
        for owner, name, current in reversed(patched):
            setattr(owner, name, current)


def _reaches(current: Any, function: Callable[..., Any]) -> bool:
    """Whether `current` is `function` or wraps it (`__wrapped__`, as `functools.wraps` sets)."""
    while current is not None:
        if current is function:
            return True
        current = getattr(current, "__wrapped__", None)
    return False


# -- the matrix-product floor ------------------------------------------------------------------------


@dataclass
class JobWork:
    """How many matrix-product passes a training job made, counted while it ran.

    The Q passes are counted by (members, rows): a call of an ensemble of `members` over `rows` rows
    each. W's passes are per member and their rows vary, so they are counted by calls and summed rows.
    """

    q_updates: dict[tuple[int, int], int] = field(default_factory=dict)
    """Gradient steps of the Q-network(s), by (members, batch)."""
    q_forwards: dict[tuple[int, int], int] = field(default_factory=dict)
    """Q forward passes outside the updates (acting and evaluation), by (members, rows)."""
    w_steps: int = 0
    """Bradley-Terry steps of W, over all members."""
    w_rows: int = 0
    """Event rows those steps ran W on, summed."""
    reward_calls: int = 0
    """Replay batches whose reward ran W."""
    reward_rows: int = 0
    """Event rows of those batches, summed."""
    w_passes: int = 0
    """Other forward passes of W (`WeightLearner.weights`: each round's mean weights, and the
    replay reward of the torch backend)."""
    w_pass_rows: int = 0
    """Rows of those passes, summed."""


def _tally(counts: dict[tuple[int, int], int], members: int, rows: int) -> None:
    counts[members, rows] = counts.get((members, rows), 0) + 1


def _count_q_update(work: JobWork, agent: Any, batch: Any, *rest: Any) -> None:
    obs = batch.obs  # (K, B, obs_dim) of an ensemble's batch, (B, obs_dim) of a torch DQN's
    members, size = (agent.members, obs.shape[1]) if obs.ndim == 3 else (1, obs.shape[0])
    _tally(work.q_updates, members, size)


def _count_q_forward(work: JobWork, agent: Any, obs: Any, *rest: Any) -> None:
    obs = np.asarray(obs)
    members, rows = (obs.shape[0], obs.shape[1]) if obs.ndim == 3 else (1, len(obs))
    _tally(work.q_forwards, members, rows)


def _count_w_step(work: JobWork, learner: Any, steps: Any, pairs: Any, *rest: Any) -> None:
    work.w_steps += 1
    work.w_rows += int(pairs.rows.size)


def _count_reward(work: JobWork, network: Any, obs: Any, *rest: Any) -> None:
    work.reward_calls += 1
    work.reward_rows += len(obs)


def _count_w_pass(work: JobWork, learner: Any, obs: Any, *rest: Any) -> None:
    work.w_passes += 1
    work.w_pass_rows += len(obs)


#: The calls `counting_work` counts, as (owner, function, counter): see `wrapped` for the owner.
COUNTED_CALLS: tuple[tuple[Any, Callable[..., Any], Callable[..., None]], ...] = (
    (QEnsemble, QEnsemble.update, _count_q_update),
    (QEnsemble, QEnsemble.q_values, _count_q_forward),
    (DQN, DQN.update, _count_q_update),
    (DQN, DQN.q_values_numpy, _count_q_forward),
    (WeightLearner, WeightLearner._step, _count_w_step),
    (WeightLearner, WeightLearner.weights, _count_w_pass),
    # The replay reward's W pass: `loop.numpy_reward` calls it by the name the loop imported it as,
    # and `loop.rewards_together` each member's products.
    (loop, weight_learner.numpy_weights, _count_reward),
    (loop, weight_learner.numpy_heads, _count_reward),
)


@contextmanager
def counting_work() -> Iterator[JobWork]:
    """Count, inside the block, the passes `job_products` turns into matrix products.

    The counted calls are wrapped for the block only: each wrapper tallies its call's shapes and
    calls the original, so the numbers trained are those of an uncounted run.
    """
    work = JobWork()
    with wrapped([(owner, function, _counter(work, count)) for owner, function, count in COUNTED_CALLS]):
        yield work


def _counter(work: JobWork, count: Callable[..., None]) -> Wrap:
    def wrap(original: Callable[..., Any]) -> Callable[..., Any]:
        def counted(*args: Any, **kwargs: Any) -> Any:
            count(work, *args)
            return original(*args, **kwargs)

        return counted

    return wrap


@dataclass(frozen=True)
class Product:
    """`calls` calls, each `stack` independent (m, k) x (k, n) matrix products (one per member)."""

    name: str
    stack: int
    m: int
    k: int
    n: int
    calls: float

    @property
    def flops(self) -> float:
        """Multiplies and adds of all the calls."""
        return 2.0 * self.calls * self.stack * self.m * self.k * self.n


@dataclass(frozen=True)
class TimedProduct(Product):
    """A `Product` with its time per call on NumPy's BLAS and on torch's CPU kernels."""

    numpy_seconds: float
    torch_seconds: float

    @property
    def seconds(self) -> float:
        """All the calls on the faster of the two kernels."""
        return self.calls * min(self.numpy_seconds, self.torch_seconds)


def _layers(widths: list[int]) -> list[tuple[int, int]]:
    return list(zip(widths[:-1], widths[1:], strict=True))


def forward_products(name: str, widths: list[int], stack: int, rows: int, calls: float) -> list[Product]:
    """One forward pass of an MLP of layer `widths` over `rows` rows: one product per layer."""
    return [
        Product(f"{name} forward {i + 1}", stack, rows, w_in, w_out, calls)
        for i, (w_in, w_out) in enumerate(_layers(widths))
    ]


def backward_products(name: str, widths: list[int], stack: int, rows: int, calls: float) -> list[Product]:
    """One backward pass over `rows` rows: every layer's weight gradient (in, rows) x (rows, out), and
    the gradient into every layer's input (rows, out) x (out, in) but the first's (that input is data)."""
    products: list[Product] = []
    for i, (w_in, w_out) in reversed(list(enumerate(_layers(widths)))):
        products.append(Product(f"{name} backward {i + 1} weights", stack, w_in, rows, w_out, calls))
        if i:
            products.append(Product(f"{name} backward {i + 1} inputs", stack, rows, w_out, w_in, calls))
    return products


def job_products(config: TrainConfig, work: JobWork) -> list[Product]:
    """The matrix products of a job of `config`'s setting that did `work`.

    A Q update is the online pass over s and s' together, the target pass over s' and the backward
    pass over s; a W step is W's forward and backward pass over its event rows; the replay reward and
    W's other passes (a round's mean weights) are forward passes. W's passes are per member, each of
    the mean number of rows (their row counts vary from step to step). Elementwise work (activations,
    Adam, the loss) is not a product and is left out: the sum is a floor under the job's time.
    """
    from prefmorl_cli.tasks import resolve

    config = resolve(config)  # the objectives the job's W weighs, as its task fills them in
    from prefmorl_cli.envs.delivery import N_ACTIONS, OBS_DIM

    q_widths = [OBS_DIM, *config.dqn.hidden, N_ACTIONS]
    products: list[Product] = []
    for (members, batch), calls in sorted(work.q_updates.items()):
        products += forward_products("Q online (s, s')", q_widths, members, 2 * batch, calls)
        products += forward_products("Q target (s')", q_widths, members, batch, calls)
        products += backward_products("Q", q_widths, members, batch, calls)
    for (members, rows), calls in sorted(work.q_forwards.items()):
        products += forward_products(f"Q act/eval ({rows} rows)", q_widths, members, rows, calls)
    inputs = config.learner.weight_inputs
    if inputs != "constant":
        n_objectives = len(config.objective_indices)
        heads = n_objectives * (N_ACTIONS if inputs == "state-action" else 1)
        w_widths = [OBS_DIM, *config.learner.hidden, heads]
        if work.w_steps and work.w_rows:
            rows = round(work.w_rows / work.w_steps)
            products += forward_products("W fit", w_widths, 1, rows, work.w_steps)
            products += backward_products("W fit", w_widths, 1, rows, work.w_steps)
        if work.reward_calls and work.reward_rows:
            rows = round(work.reward_rows / work.reward_calls)
            products += forward_products("W reward", w_widths, 1, rows, work.reward_calls)
        if work.w_passes and work.w_pass_rows:
            rows = round(work.w_pass_rows / work.w_passes)
            products += forward_products("W other passes", w_widths, 1, rows, work.w_passes)
    return products


def _seconds_per_call(call: Any, budget: float, repeats: int = 3) -> float:
    """Best of `repeats` mean times of `call` over enough calls to fill about `budget` seconds."""
    call()
    start = time.perf_counter()
    call()
    calls = max(int(budget / max(time.perf_counter() - start, 1e-7)), 1)
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            call()
        best = min(best, (time.perf_counter() - start) / calls)
    return best


def _time_product(a: np.ndarray, b: np.ndarray, budget: float) -> tuple[float, float]:
    """Seconds per call of a @ b on NumPy and on torch, each writing into a preallocated result."""
    out = np.matmul(a, b)
    ta, tb, tout = torch.from_numpy(a), torch.from_numpy(b), torch.from_numpy(out)
    return (
        _seconds_per_call(lambda: np.matmul(a, b, out=out), budget),
        _seconds_per_call(lambda: torch.matmul(ta, tb, out=tout), budget),
    )


def time_products(products: list[Product], seed: int = 0, budget: float = 0.02) -> list[TimedProduct]:
    """Time each product alone on NumPy (`np.matmul`) and on torch (`torch.matmul`) on random float32
    operands; a shape is timed once however often it occurs."""
    rng = np.random.default_rng(seed)
    cache: dict[tuple[int, int, int, int], tuple[float, float]] = {}
    timed = []
    for p in products:
        shape = (p.stack, p.m, p.k, p.n)
        if shape not in cache:
            lead = (p.stack,) if p.stack > 1 else ()
            a = rng.standard_normal((*lead, p.m, p.k), dtype=np.float32)
            b = rng.standard_normal((*lead, p.k, p.n), dtype=np.float32)
            cache[shape] = _time_product(a, b, budget)
        numpy_seconds, torch_seconds = cache[shape]
        timed.append(TimedProduct(**asdict(p), numpy_seconds=numpy_seconds, torch_seconds=torch_seconds))
    return timed


# -- training ----------------------------------------------------------------------------------------

#: The phases `bench train` splits a run's wall time into, in the order it prints them.
PHASES: tuple[str, ...] = ("env", "act", "dqn", "w_fit", "eval", "records", "checkpoints", "other")


@dataclass(frozen=True)
class TrainBenchResult:
    """One timed training job: `members` seeds of one setting, `steps` env steps each."""

    name: str
    members: int
    steps: int
    seconds: float
    peak_rss_mb: float
    shares: dict[str, float]
    products: tuple[TimedProduct, ...] = ()
    """The matrix products the job multiplied, each timed alone on the faster of NumPy and torch."""

    @property
    def steps_per_second(self) -> float:
        """Env steps of all members per second of wall time: the job uses one core."""
        return self.members * self.steps / self.seconds

    @property
    def product_seconds(self) -> float:
        """Seconds the job's matrix products take with nothing around them, on the faster kernel each."""
        return sum(p.seconds for p in self.products)

    @property
    def ceiling(self) -> float:
        """Env steps/s the job would reach if its matrix products were all it did (inf without any)."""
        seconds = self.product_seconds
        return self.members * self.steps / seconds if seconds > 0 else float("inf")


#: Where `bench train` splits a run's time: (owner, function, phase), each a call the training code
#: makes through `owner` (see `wrapped`) whose time counts to `phase`. tests/test_bench.py checks that
#: short runs make every one of these calls, so that none can silently stop being timed.
PHASE_CALLS: tuple[tuple[Any, Callable[..., Any], str], ...] = (
    (DeliveryVectorEnv, DeliveryVectorEnv.step, "env"),
    (DQN, DQN.act, "act"),
    (QEnsemble, QEnsemble.act, "act"),
    (ReplayBuffer, ReplayBuffer.sample, "dqn"),
    (WeightLearner, WeightLearner.reward, "dqn"),
    (loop, loop.rewards_together, "dqn"),
    (DQN, DQN.update, "dqn"),
    (QEnsemble, QEnsemble.update, "dqn"),
    (loop, loop.fit_weights, "w_fit"),
    (loop, loop.evaluate_task, "eval"),
    (loop.EpisodeRecorder, loop.EpisodeRecorder.record, "records"),
    (TrajectoryBuffer, TrajectoryBuffer.add, "records"),
    (runner, runner.commit_checkpoint, "checkpoints"),
)
#: The loop's reward-function factories: what they build is the per-batch call, timed as "dqn".
REWARD_FACTORIES: tuple[tuple[Any, Callable[..., Any]], ...] = (
    (loop, loop.fixed_reward),
    (loop, loop.numpy_reward),
)


class _PhaseTimer:
    """Exclusive wall time per phase: a phase entered inside another pauses the outer one."""

    def __init__(self) -> None:
        self.totals = dict.fromkeys(PHASES, 0.0)
        self._stack: list[tuple[str, float]] = []

    def timing(self, phase: str) -> Wrap:
        """A `Wrap` whose function counts its time to `phase`."""

        def wrap(original: Callable[..., Any]) -> Callable[..., Any]:
            # `wraps` keeps the function's attributes: a reward built by `loop.numpy_reward` names
            # its W, which decides how `loop.sample_together` computes the members' rewards.
            @functools.wraps(original)
            def timed(*args: Any, **kwargs: Any) -> Any:
                self._enter(phase)
                try:
                    return original(*args, **kwargs)
                finally:
                    self._leave()

            return timed

        return wrap

    def timing_results(self, phase: str) -> Wrap:
        """A `Wrap` of a factory: the functions it builds count their time to `phase`."""

        def wrap(factory: Callable[..., Any]) -> Callable[..., Any]:
            def build(*args: Any, **kwargs: Any) -> Any:
                return self.timing(phase)(factory(*args, **kwargs))

            return build

        return wrap

    def calls(self) -> list[tuple[Any, Callable[..., Any], Wrap]]:
        """What `wrapped` takes to time every phase of a training run."""
        timed = [(owner, function, self.timing(phase)) for owner, function, phase in PHASE_CALLS]
        return timed + [(owner, factory, self.timing_results("dqn")) for owner, factory in REWARD_FACTORIES]

    def _enter(self, phase: str) -> None:
        now = time.perf_counter()
        if self._stack:
            outer, since = self._stack[-1]
            self.totals[outer] += now - since
        self._stack.append((phase, now))

    def _leave(self) -> None:
        now = time.perf_counter()
        phase, since = self._stack.pop()
        self.totals[phase] += now - since
        if self._stack:
            self._stack[-1] = (self._stack[-1][0], now)


def time_training(configs: list[dict[str, Any]], runs_dir: str) -> dict[str, Any]:
    """Train `configs` (seeds of one setting) as a sweep worker does, timing each phase.

    The reward functions are wrapped where they are built, so their calls count as DQN updates.
    """
    import resource

    from prefmorl_cli.config import from_dict

    runner.training_process()
    timer = _PhaseTimer()
    train_configs = [from_dict(TrainConfig, c) for c in configs]
    with wrapped(timer.calls()), counting_work() as work:
        start = time.perf_counter()
        runner.train_and_store_many(train_configs, Path(runs_dir))
        seconds = time.perf_counter() - start
    timer.totals["other"] = seconds - sum(v for k, v in timer.totals.items() if k != "other")
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    # Timed after the job, in the same one-thread process, so the kernels run as the job's did.
    products = [asdict(p) for p in time_products(job_products(train_configs[0], work))]
    return {
        "seconds": seconds,
        "peak_rss_mb": peak_kb / 1024,
        "totals": timer.totals,
        "products": products,
    }


def reproduce_job(members: int) -> str:
    """Name of the `bench_train` job that trains as `make reproduce` does: the default pmorl
    configuration's seeds together."""
    return f"pmorl, {members} seeds together"


def bench_train(steps: int = 50_000, seed: int = 0, members: int = 5) -> list[TrainBenchResult]:
    """A pmorl run and a dqn run of `steps` env steps, and `members` pmorl seeds trained together
    as `make reproduce` trains them; each in a fresh process so its peak memory is its own."""
    import tempfile

    base = TrainConfig(total_steps=steps, seed=seed)
    seeds = [replace(base, seed=seed + i) for i in range(members)]
    numpy_fit = replace(base.learner, backend="numpy")
    cases = [
        ("pmorl, 1 seed", [base]),
        ("dqn, 1 seed", [replace(base, method="dqn")]),
        (reproduce_job(members), seeds),
        (f"dqn, {members} seeds together", [replace(c, method="dqn") for c in seeds]),
        (
            f"{reproduce_job(members)}, --w-backend numpy",
            [replace(c, learner=numpy_fit) for c in seeds],
        ),
    ]
    results = []
    for name, configs in cases:
        with tempfile.TemporaryDirectory(prefix="prefmorl-bench-") as runs_dir:
            try:
                timing = in_fresh_process(
                    "train", {"configs": [to_dict(c) for c in configs], "runs_dir": runs_dir}
                )
            except BenchProcessFailed as failed:
                raise RuntimeError(f"bench train {name!r} failed: {failed.last}") from None
        total = timing["seconds"]
        shares = {phase: timing["totals"][phase] / total for phase in PHASES}
        products = tuple(TimedProduct(**p) for p in timing["products"])
        results.append(
            TrainBenchResult(name, len(configs), steps, total, timing["peak_rss_mb"], shares, products)
        )
    return results


if __name__ == "__main__":
    import json
    import sys

    if sys.argv[1:] == ["train"]:
        job = json.loads(sys.stdin.read())
        print(json.dumps(time_training(job["configs"], job["runs_dir"])))
    elif sys.argv[1:] == ["lunar-lander"]:
        print(json.dumps(_time_lunar_lander(json.loads(sys.stdin.read()))))
