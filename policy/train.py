"""Train the docking policy with TD3 (stable-baselines3) and export the actor.

    rovshield train --timesteps 60000 --seed 0 --checkpoint-every 10000 --out DIR

(the command that reproduces the shipped actor, policy/weights/TRAINING.md).

Fixed seed; torch on one thread. Initial states come from the training box
([training_initial_state] in configs/profile.toml), narrower than the operational profile.
The actor is SB3's TD3 actor with net_arch [64, 64] (Linear+ReLU, Linear+ReLU, Linear+tanh)
on the normalised docking state (policy.actor OBS_CENTRE / OBS_SCALE, folded into the first
layer on export).

Smoothness (the shield verifies the policy over a box of states, so its command must vary
smoothly with the state; policy/weights/TRAINING.md has the measurements):
- control-effort terms in the reward (sim_stub.env.RewardSettings: |a|^2 and |a_k - a_{k-1}|^2);
- observation noise: the agent sees the state plus uniform noise of the perception's order
  (domain randomisation; the env's true state is untouched);
- exploration noise decayed linearly from exploration_sigma to final_exploration_sigma over
  the second part of the run;
- L2 weight decay on the actor's optimizer only (the critics are not decayed);
- optional spatial smoothness regularisation of the actor (CAPS, Mysore et al. 2021): after
  each delayed actor update, one more actor step on
      smoothness_weight * mean_batch |mu(s + delta) - mu(s)|^2,  delta ~ U(box),
  the box being smoothness_box (raw units);
- optional interval regularisation (as in certified training): one more actor step on
      interval_weight * mean_batch sum_j (hi_j - lo_j),
  [lo, hi] the interval bound of the command over s +- smoothness_box: a command that a
  verifier can enclose tightly. Safety is not in any of these terms.

Writes actor.pt, actor.onnx, training_log.csv (one row per episode) and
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
from sim_stub.env import RewardSettings

__all__ = ["TrainSettings", "TrainResult", "train"]


@dataclass(frozen=True)
class TrainSettings:
    """TD3 hyper-parameters (SB3 names), the smoothness terms and the run's size.

    observation_noise and smoothness_box are half-widths per state (x, y, z, psi, u, v, w, r)
    in raw units [m, rad, m/s, rad/s]; exploration noise decays linearly from
    exploration_sigma (until sigma_decay_start * timesteps) to final_exploration_sigma (at
    timesteps).
    """

    timesteps: int = 60_000
    seed: int = 0
    learning_rate: float = 1e-3
    buffer_size: int = 200_000
    learning_starts: int = 2_000
    batch_size: int = 128
    gamma: float = 0.98
    tau: float = 0.005
    exploration_sigma: float = 0.2
    final_exploration_sigma: float = 0.05
    sigma_decay_start: float = 0.5
    critic_hidden: tuple[int, ...] = (128, 128)
    reward: RewardSettings = RewardSettings()
    observation_noise: tuple[float, ...] = (0.03,) * 8
    actor_weight_decay: float = 1e-4
    smoothness_weight: float = 7.0
    interval_weight: float = 0.0
    smoothness_box: tuple[float, ...] = (0.06, 0.06, 0.04, 0.06, 0.1, 0.1, 0.06, 0.1)
    checkpoint_every: int = 0  # export the actor every N steps into out/checkpoints (0: never)

    def __post_init__(self) -> None:
        for name in ("observation_noise", "smoothness_box"):
            values = np.asarray(getattr(self, name), dtype=float)
            if values.shape != (8,) or not np.all(np.isfinite(values)) or np.any(values < 0):
                raise ValueError(f"TrainSettings.{name} must be 8 finite values >= 0")
        if not 0.0 <= self.sigma_decay_start <= 1.0:
            raise ValueError("TrainSettings.sigma_decay_start must be in [0, 1]")
        if min(self.smoothness_weight, self.interval_weight, self.actor_weight_decay) < 0:
            raise ValueError(
                "TrainSettings smoothness_weight, interval_weight, actor_weight_decay must be >= 0"
            )

    def sigma_at(self, step: int) -> float:
        """Exploration noise standard deviation at environment step `step`."""
        start = self.sigma_decay_start * self.timesteps
        if step <= start or self.timesteps <= start:
            return self.exploration_sigma
        fraction = min(1.0, (step - start) / (self.timesteps - start))
        return self.exploration_sigma + fraction * (
            self.final_exploration_sigma - self.exploration_sigma
        )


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


def _make_env(settings: TrainSettings) -> Any:
    import gymnasium as gym

    from shield.plant.profile import load_profile
    from sim_stub.env import BlueROVDockEnv

    noise_half_width = np.asarray(settings.observation_noise, dtype=float)

    class NoisyNormalisedObservation(gym.ObservationWrapper):
        """(obs + noise - OBS_CENTRE) / OBS_SCALE, noise ~ U(-h, h) per state: the actor's
        fixed input normalisation, applied to a noisy estimate as perception would give."""

        def __init__(self, env: gym.Env) -> None:
            super().__init__(env)
            self.observation_space = gym.spaces.Box(-np.inf, np.inf, (8,), np.float32)
            self._noise_rng = np.random.default_rng(settings.seed + 1)

        def observation(self, observation: np.ndarray) -> np.ndarray:
            noise = noise_half_width * self._noise_rng.uniform(-1.0, 1.0, 8)
            return ((observation + noise - OBS_CENTRE) / OBS_SCALE).astype(np.float32)

    env = BlueROVDockEnv(
        profile=load_profile(section="training_initial_state"), reward=settings.reward
    )
    return NoisyNormalisedObservation(env)


def _interval_width(mu: Any, centre: Any, radius: Any) -> Any:
    """Interval bound propagation through mu (Linear / ReLU / Tanh modules) of the boxes
    centre +- radius (torch, (B, n) and (n,)): the output widths hi - lo, (B, n_out)."""
    from torch import nn

    mid, rad = centre, radius.expand_as(centre)
    for module in mu:
        if isinstance(module, nn.Linear):
            # W [m - r, m + r] + b = [W m + b - |W| r, W m + b + |W| r]
            mid, rad = module(mid), rad @ module.weight.abs().T
        else:  # monotone activation
            lo, hi = module(mid - rad), module(mid + rad)
            mid, rad = (hi + lo) / 2.0, (hi - lo) / 2.0
    return 2.0 * rad


def _smooth_td3_class() -> Any:
    """SB3's TD3 plus the optional spatial smoothness step on the actor (module docstring)."""
    import torch
    from stable_baselines3 import TD3

    class SmoothTD3(TD3):
        smoothness_weight: float = 0.0
        interval_weight: float = 0.0
        smoothness_box: Any = None  # torch (8,) half-widths in normalised units

        def train(self, gradient_steps: int, batch_size: int = 100) -> None:
            super().train(gradient_steps, batch_size)
            regularised = self.smoothness_weight > 0.0 or self.interval_weight > 0.0
            if not regularised or self._n_updates % self.policy_delay != 0:
                return
            obs = self.replay_buffer.sample(batch_size).observations  # type: ignore[union-attr]
            loss = torch.zeros(())
            if self.smoothness_weight > 0.0:
                delta = (torch.rand_like(obs) * 2.0 - 1.0) * self.smoothness_box
                # L_s = w * mean_batch |mu(s + delta) - mu(s)|^2
                difference = self.actor(obs + delta) - self.actor(obs)
                loss = loss + self.smoothness_weight * difference.pow(2).sum(dim=1).mean()
            if self.interval_weight > 0.0:
                # L_i = w * mean_batch sum_j (hi_j - lo_j): interval bound of the command over
                # the box s +- smoothness_box (what a verifier has to enclose)
                width = _interval_width(self.actor.mu, obs, self.smoothness_box)
                loss = loss + self.interval_weight * width.sum(dim=1).mean()
            self.actor.optimizer.zero_grad()
            loss.backward()
            self.actor.optimizer.step()

    return SmoothTD3


def train(
    settings: TrainSettings, out_dir: str | Path = WEIGHTS_DIR, progress: bool = False
) -> TrainResult:
    """Run TD3 for settings.timesteps environment steps and export the actor to out_dir."""
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import ActionNoise

    torch.set_num_threads(1)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    env = _make_env(settings)

    class ScheduledNormalNoise(ActionNoise):
        """Gaussian exploration noise whose sigma the callback sets (TrainSettings.sigma_at)."""

        def __init__(self) -> None:
            super().__init__()
            self.sigma = settings.exploration_sigma

        def __call__(self) -> np.ndarray:
            return np.random.normal(0.0, self.sigma, 4).astype(np.float32)

    action_noise = ScheduledNormalNoise()
    episodes: list[tuple[int, float, str]] = []

    class EpisodeLog(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self._return = 0.0

        def _on_step(self) -> bool:
            action_noise.sigma = settings.sigma_at(self.num_timesteps)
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

    model = _smooth_td3_class()(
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
        action_noise=action_noise,
        policy_kwargs={"net_arch": {"pi": list(HIDDEN), "qf": list(settings.critic_hidden)}},
        seed=settings.seed,
        device="cpu",
        verbose=0,
    )
    # L2 weight decay on the actor only (policy_kwargs' optimizer_kwargs would decay the critics)
    for group in model.actor.optimizer.param_groups:
        group["weight_decay"] = settings.actor_weight_decay
    model.smoothness_weight = settings.smoothness_weight
    model.interval_weight = settings.interval_weight
    model.smoothness_box = torch.as_tensor(
        np.asarray(settings.smoothness_box) / OBS_SCALE, dtype=torch.float32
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
