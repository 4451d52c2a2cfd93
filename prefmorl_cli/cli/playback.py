"""Watching an agent: one greedy episode in the terminal, or as a GIF."""

from __future__ import annotations

import os
import time
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image
from rich.console import Console

from prefmorl_cli.arguments import ensure_parent
from prefmorl_cli.config import from_dict
from prefmorl_cli.envs import EfficientDelivery
from prefmorl_cli.envs.delivery import EnvConfig
from prefmorl_cli.reference.planner import Planner
from prefmorl_cli.training.evaluation import Policy


def play_episode(
    policy: Policy | None,
    env_config: EnvConfig | Mapping[str, Any],
    seed: int,
    *,
    ansi: bool = False,
    gif: Path | None = None,
    console: Console | None = None,
    planner: Planner | None = None,
    delay: float = 0.0,
) -> float:
    """Play one episode with a greedy `policy` (or a `planner` reading the raw state); print its
    frames and/or write them as a GIF (`Task.playback`). `env_config`: the world, or a run's env
    kwargs. Returns the deliveries."""
    if not isinstance(env_config, EnvConfig):
        env_config = from_dict(EnvConfig, dict(env_config))
    env = EfficientDelivery(render_mode="rgb_array", **asdict(env_config))
    obs, info = env.reset(seed=seed)
    frames = [env.render()]
    deliveries, done = 0.0, False
    while not done:
        if ansi and console is not None:
            console.print(_ansi(env), highlight=False)
            time.sleep(delay)
        action = planner.act(info) if planner is not None else int(policy(obs[None, :])[0])
        obs, reward, terminated, truncated, info = env.step(action)
        deliveries += float(reward[0])
        done = terminated or truncated
        frames.append(env.render())
    if ansi and console is not None:
        console.print(_ansi(env), highlight=False)
        console.print(f"deliveries: {deliveries:.0f}")
    if gif is not None:
        write_gif(frames, gif)
    return deliveries


def _ansi(env: EfficientDelivery) -> str:
    from prefmorl_cli.envs.delivery import render_ansi

    return render_ansi(env)


def write_gif(frames: list[np.ndarray], path: Path, fps: int = 6) -> None:
    """Write RGB frames as a looping GIF, atomically (dot-prefixed temp file, then rename)."""
    path = Path(path)
    if path.suffix.lower() != ".gif":
        raise ValueError(f"--gif needs a .gif file name, got {path.name}")
    scale = 2
    images = [Image.fromarray(np.kron(f, np.ones((scale, scale, 1), dtype=np.uint8))) for f in frames]
    # check_output_file accepted the path before the episode was played: make its missing folders.
    ensure_parent(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    images[0].save(
        tmp, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0
    )
    os.replace(tmp, path)
