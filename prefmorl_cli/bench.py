"""Benchmarks that print their figures (speed targets are checked here, never in unit tests)."""

from __future__ import annotations

import time
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from prefmorl_cli.envs import ENV_ID, DeliveryVectorEnv, EfficientDelivery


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
