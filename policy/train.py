"""Train the docking policy with TD3 (stable-baselines3) and export the actor.

    rovshield train --timesteps 175000 --seed 0 --out policy/weights

Fixed seed; torch on one thread. Initial states come from the training box
([training_initial_state] in configs/profile.toml), narrower than the operational profile.
The actor is SB3's TD3 actor with net_arch [64, 64] (Linear+ReLU, Linear+ReLU, Linear+tanh)
on the normalised docking state (policy.actor OBS_CENTRE / OBS_SCALE, folded into the first
layer on export). Writes actor.pt, actor.onnx, training_log.csv (one row per episode) and
training_curve.png into the output folder.
"""

from __future__ import annotations

import csv
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from policy.actor import HIDDEN, OBS_CENTRE, OBS_SCALE, WEIGHTS_DIR, export_actor

__all__ = ["TrainSettings", "TrainResult", "train"]


@dataclass(frozen=True)
class TrainSettings:
    """TD3 hyper-parameters (SB3 names) and the run's size."""

    timesteps: int = 175_000
    seed: int = 0
    learning_rate: float = 1e-3
    buffer_size: int = 200_000
    learning_starts: int = 5_000
    batch_size: int = 256
    gamma: float = 0.98
    tau: float = 0.005
    exploration_sigma: float = 0.2
    critic_hidden: tuple[int, ...] = (256, 256)
    checkpoint_every: int = 0  # export the actor every N steps into out/checkpoints (0: never)


@dataclass
class TrainResult:
    """Paths written and the per-episode log (timestep at end, return, outcome)."""

    actor_pt: Path
    actor_onnx: Path
    curve_png: Path
    log_csv: Path
    wall_time_s: float
    episodes: list[tuple[int, float, str]] = field(default_factory=list)
    model: Any = None  # the trained stable_baselines3 TD3 model


def _make_env() -> Any:
    import gymnasium as gym

    from shield.plant.profile import load_profile
    from sim_stub.env import BlueROVDockEnv

    class NormalisedObservation(gym.ObservationWrapper):
        """(obs - OBS_CENTRE) / OBS_SCALE: the actor's fixed input normalisation."""

        def __init__(self, env: gym.Env) -> None:
            super().__init__(env)
            self.observation_space = gym.spaces.Box(-np.inf, np.inf, (8,), np.float32)

        def observation(self, observation: np.ndarray) -> np.ndarray:
            return ((observation - OBS_CENTRE) / OBS_SCALE).astype(np.float32)

    return NormalisedObservation(
        BlueROVDockEnv(profile=load_profile(section="training_initial_state"))
    )


def train(
    settings: TrainSettings, out_dir: str | Path = WEIGHTS_DIR, progress: bool = False
) -> TrainResult:
    """Run TD3 for settings.timesteps environment steps and export the actor to out_dir."""
    import torch
    from stable_baselines3 import TD3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    torch.set_num_threads(1)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    env = _make_env()
    episodes: list[tuple[int, float, str]] = []

    class EpisodeLog(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self._return = 0.0

        def _on_step(self) -> bool:
            self._return += float(self.locals["rewards"][0])
            if self.locals["dones"][0]:
                info = self.locals["infos"][0]
                episodes.append((self.num_timesteps, self._return, info.get("outcome", "?")))
                self._return = 0.0
                if progress and len(episodes) % 50 == 0:
                    recent = [e[2] for e in episodes[-50:]]
                    n_dock, n_hit = recent.count("docked"), recent.count("collision")
                    print(
                        f"t={self.num_timesteps} episodes={len(episodes)} "
                        f"docked={n_dock}/50 collision={n_hit}/50",
                        flush=True,
                    )
            every = settings.checkpoint_every
            if every and self.num_timesteps % every == 0:
                export_actor(
                    self.model.actor.mu, out / "checkpoints" / f"step_{self.num_timesteps}"
                )
            # Stop right after the last environment step, before SB3's trailing gradient step:
            # the exported actor is then the one as of step N, identical to the checkpoint at
            # step N of any longer run with the same seed.
            return self.num_timesteps < settings.timesteps

    model = TD3(
        "MlpPolicy",
        env,
        learning_rate=settings.learning_rate,
        buffer_size=settings.buffer_size,
        learning_starts=settings.learning_starts,
        batch_size=settings.batch_size,
        gamma=settings.gamma,
        tau=settings.tau,
        train_freq=1,
        gradient_steps=1,
        action_noise=NormalActionNoise(np.zeros(4), settings.exploration_sigma * np.ones(4)),
        policy_kwargs={"net_arch": {"pi": list(HIDDEN), "qf": list(settings.critic_hidden)}},
        seed=settings.seed,
        device="cpu",
        verbose=0,
    )
    start = time.monotonic()
    model.learn(total_timesteps=settings.timesteps, callback=EpisodeLog())
    wall = time.monotonic() - start
    actor_pt, actor_onnx = export_actor(model.actor.mu, out)
    log_csv = out / "training_log.csv"
    with log_csv.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["timestep", "return", "outcome"])
        writer.writerows((t, f"{r:.3f}", o) for t, r, o in episodes)
    curve_png = out / "training_curve.png"
    plot_training_curve(episodes, curve_png, title=f"TD3 docking, seed {settings.seed}")
    return TrainResult(actor_pt, actor_onnx, curve_png, log_csv, wall, episodes, model)


def plot_training_curve(episodes: list[tuple[int, float, str]], path: Path, title: str) -> None:
    """Episode return and docked/collision rates (rolling over 50 episodes) vs timesteps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_ret, ax_rate) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    if episodes:
        t = np.array([e[0] for e in episodes])
        ret = np.array([e[1] for e in episodes])
        docked = np.array([e[2] == "docked" for e in episodes], dtype=float)
        collided = np.array([e[2] == "collision" for e in episodes], dtype=float)
        window = max(1, min(50, len(episodes)))
        kernel = np.ones(window) / window

        def rolling(a: np.ndarray) -> np.ndarray:
            return np.convolve(a, kernel, mode="valid")

        tr = t[window - 1 :]
        ax_ret.plot(t, ret, ".", ms=2, alpha=0.3, color="grey", label="episode")
        ax_ret.plot(tr, rolling(ret), color="C0", label=f"mean of {window}")
        ax_rate.plot(tr, rolling(docked), color="C2", label="docked")
        ax_rate.plot(tr, rolling(collided), color="C3", label="collision")
    ax_ret.set_ylabel("episode return")
    ax_ret.legend(loc="lower right")
    ax_ret.set_title(title)
    ax_rate.set_ylabel(f"rate (rolling {50} episodes)")
    ax_rate.set_xlabel("environment steps")
    ax_rate.set_ylim(-0.02, 1.02)
    ax_rate.legend(loc="center right")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_progress_log(
    progress_path: Path,
    path: Path,
    title: str,
    shipped_step: int | None = None,
    checkpoints: dict[int, float] | None = None,
) -> None:
    """Training curve from the `--progress` lines ("t=T episodes=E docked=D/50 collision=C/50",
    rates over the last 50 episodes of exploration-noise training); `checkpoints` maps a step
    to the docking rate of that checkpoint's actor on the operational profile (no noise)."""
    import re

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pattern = re.compile(r"t=(\d+) episodes=\d+ docked=(\d+)/50 collision=(\d+)/50")
    rows = [
        tuple(map(int, m.groups()))
        for m in map(pattern.match, progress_path.read_text().splitlines())
        if m
    ]
    t = np.array([r[0] for r in rows])
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(t, [r[1] / 50 for r in rows], color="C2", label="docked (training, last 50 episodes)")
    ax.plot(
        t, [r[2] / 50 for r in rows], color="C3", label="collision (training, last 50 episodes)"
    )
    if checkpoints:
        steps = sorted(checkpoints)
        ax.plot(
            steps,
            [checkpoints[s] for s in steps],
            "ko",
            label="checkpoint: docked, operational profile",
        )
    if shipped_step is not None:
        ax.axvline(
            shipped_step, color="grey", ls="--", label=f"shipped actor (step {shipped_step})"
        )
    ax.set_xlabel("environment steps")
    ax.set_ylabel("rate")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title)
    ax.legend(loc="center right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
