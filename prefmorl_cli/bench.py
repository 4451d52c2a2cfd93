"""Benchmarks that print their figures (speed targets are checked here, never in unit tests)."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from prefmorl_cli.config import DQNConfig, EnvConfig, TrainConfig, to_dict
from prefmorl_cli.envs import ENV_ID, SCALAR_ENV_ID, DeliveryVectorEnv, EfficientDelivery
from prefmorl_cli.evaluate import EvalSummary, Policy, evaluate
from prefmorl_cli.train import train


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
    steps: int, seed: int, eval_episodes: int = 100, eval_seed: int = 1_000_000, threads: int | None = 1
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

    @property
    def steps_per_second(self) -> float:
        """Env steps of all members per second of wall time: the job uses one core."""
        return self.members * self.steps / self.seconds


class _PhaseTimer:
    """Exclusive wall time per phase: a phase entered inside another pauses the outer one."""

    def __init__(self) -> None:
        self.totals = dict.fromkeys(PHASES, 0.0)
        self._stack: list[tuple[str, float]] = []

    def wrap(self, owner: Any, name: str, phase: str) -> None:
        original = getattr(owner, name)
        timer = self

        def timed(*args: Any, **kwargs: Any) -> Any:
            timer._enter(phase)
            try:
                return original(*args, **kwargs)
            finally:
                timer._leave()

        setattr(owner, name, timed)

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


def _instrument(timer: _PhaseTimer) -> None:
    from prefmorl_cli import buffer, dqn, ensemble, runner, train, trajectories, weights

    timer.wrap(DeliveryVectorEnv, "step", "env")
    timer.wrap(dqn.DQN, "act", "act")
    timer.wrap(ensemble.QEnsemble, "act", "act")
    for owner, name in (
        (buffer.ReplayBuffer, "sample"),
        (weights.WeightLearner, "reward"),
        (dqn.DQN, "update"),
        (ensemble.QEnsemble, "update"),
    ):
        timer.wrap(owner, name, "dqn")
    timer.wrap(train, "fit_weights", "w_fit")
    timer.wrap(train, "evaluate", "eval")
    timer.wrap(train.EpisodeRecorder, "record", "records")
    timer.wrap(trajectories.TrajectoryBuffer, "add", "records")
    timer.wrap(runner, "commit_checkpoint", "checkpoints")


def _timing_results(build: Any, timer: _PhaseTimer) -> Any:
    """`build` (a reward-function factory) whose products are timed as DQN-update work."""

    def timed_build(*args: Any, **kwargs: Any) -> Any:
        holder = SimpleNamespace(fn=build(*args, **kwargs))
        timer.wrap(holder, "fn", "dqn")
        return holder.fn

    return timed_build


def time_training(configs: list[dict[str, Any]], runs_dir: str) -> dict[str, Any]:
    """Train `configs` (seeds of one setting) as a sweep worker does, timing each phase.

    The reward functions are wrapped where they are built, so their calls count as DQN updates.
    """
    import resource

    from prefmorl_cli import runner, train
    from prefmorl_cli.config import from_dict

    runner.one_thread()
    timer = _PhaseTimer()
    _instrument(timer)
    for name in ("fixed_reward", "numpy_reward"):  # what they build is the per-batch call to time
        setattr(train, name, _timing_results(getattr(train, name), timer))
    start = time.perf_counter()
    runner.train_and_store_many([from_dict(TrainConfig, c) for c in configs], Path(runs_dir))
    seconds = time.perf_counter() - start
    timer.totals["other"] = seconds - sum(v for k, v in timer.totals.items() if k != "other")
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    return {"seconds": seconds, "peak_rss_mb": peak_kb / 1024, "totals": timer.totals}


def bench_train(steps: int = 50_000, seed: int = 0, members: int = 5) -> list[TrainBenchResult]:
    """A pmorl run and a dqn run of `steps` env steps, and `members` pmorl seeds trained together
    as `make reproduce` trains them; each in a fresh process so its peak memory is its own."""
    import json
    import subprocess
    import sys
    import tempfile

    base = TrainConfig(total_steps=steps, seed=seed)
    seeds = [replace(base, seed=seed + i) for i in range(members)]
    numpy_fit = replace(base.learner, backend="numpy")
    cases = [
        ("pmorl, 1 seed", [base]),
        ("dqn, 1 seed", [replace(base, method="dqn")]),
        (f"pmorl, {members} seeds together", seeds),
        (f"dqn, {members} seeds together", [replace(c, method="dqn") for c in seeds]),
        (
            f"pmorl, {members} seeds together, --w-backend numpy",
            [replace(c, learner=numpy_fit) for c in seeds],
        ),
    ]
    results = []
    for name, configs in cases:
        with tempfile.TemporaryDirectory(prefix="prefmorl-bench-") as runs_dir:
            payload = json.dumps({"configs": [to_dict(c) for c in configs], "runs_dir": runs_dir})
            done = subprocess.run(
                [sys.executable, "-m", "prefmorl_cli.bench", "train"],
                input=payload.encode(),
                capture_output=True,
                check=False,
            )
        if done.returncode != 0:
            raise RuntimeError(
                f"bench train {name!r} failed: {done.stderr.decode().strip().splitlines()[-1:]}"
            )
        timing = json.loads(done.stdout.decode().strip().splitlines()[-1])
        total = timing["seconds"]
        shares = {phase: timing["totals"][phase] / total for phase in PHASES}
        results.append(TrainBenchResult(name, len(configs), steps, total, timing["peak_rss_mb"], shares))
    return results


if __name__ == "__main__":
    import json
    import sys

    if sys.argv[1:] == ["train"]:
        job = json.loads(sys.stdin.read())
        print(json.dumps(time_training(job["configs"], job["runs_dir"])))
