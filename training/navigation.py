"""Train (and evaluate) the end-to-end RL navigation baseline: PPO with parameter sharing.

One network drives every agent from its own observation (turned into
:func:`controllers.rl_navigation.nav_features`). The ParallelEnv becomes an SB3 vector env
through SuperSuit: ``black_death_v3`` (finished agents leave the env; the vector env needs a
fixed agent set, so they get zero observations until the episode ends) ->
``pettingzoo_env_to_vec_env_v1`` (one vector slot per agent) -> ``ConcatVecEnv`` over copies of
the training scenarios. Reward shaping goes through the env's ``RewardWeights``.

Every ``--eval-every`` steps the deterministic policy is evaluated on scenario 1 with seeds
disjoint from the benchmark's (10_000+), through the bench's own loop
(:func:`semnav_bench.rollout.run_episode`); the best checkpoint by completion rate is kept.
The model goes to ``out/models/rl_navigation.zip`` and the curve to
``out/training/rl_navigation.csv`` / ``.png`` (``--output`` / ``--results`` elsewhere);
``--update-committed`` writes over the shipped ``controllers/models/rl_navigation.zip`` and
``results/training/`` instead. ``--evaluate`` reads ``--output``, by default the shipped model.

Usage::

    python -m training.navigation --steps 500000 --seed 0    # ~6.5 min, 1 core
    python -m training.navigation --smoke                    # a few hundred steps
    python -m training.navigation --evaluate --runs 25       # scenarios 1-4, seeds 0-24
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from controllers.rl_navigation import DEFAULT_MODEL, RLNavigationPolicy, feature_space, nav_features
from semnav_bench.outputs import OUT, add_update_flag, choose_output
from semnav_env.rewards import RewardWeights

RESULTS_DIR = OUT / "training"  # default; the committed curves are in results/training
MODEL_OUT = OUT / "models" / "rl_navigation.zip"  # default; the shipped model is DEFAULT_MODEL
TRAIN_SCENARIOS = ("scenario1", "scenario1", "scenario1", "scenario2")
# Shaping (the env's reward terms): progress in metres is the dense signal; a collision step
# costs as much as 2 m of progress, so sliding along walls never pays; the goal bonus makes
# finishing worth more than loitering near the last interface; a small time cost breaks ties
# towards fast routes.
REWARD_WEIGHTS = RewardWeights(
    progress=1.0, goal=10.0, collision=2.0, control_effort=0.01, time=0.01
)


def make_vec_env(
    scenarios: Sequence[str],
    *,
    max_cycles: int = 400,
    reward_weights: RewardWeights = REWARD_WEIGHTS,
) -> Any:
    """An SB3 vector env with one slot per agent of every copy in ``scenarios``.

    All scenarios must have the same number of agents (SuperSuit concatenates fixed slots).

    Example:
        >>> venv = make_vec_env(["scenario1", "scenario2"], max_cycles=20)
        >>> venv.num_envs
        4
    """
    import supersuit as ss
    from stable_baselines3.common.vec_env import VecMonitor
    from supersuit.vector import ConcatVecEnv

    import semnav_env

    space = feature_space()

    def one(scenario: str):
        def build():
            env = semnav_env.parallel_env(
                scenario, max_cycles=max_cycles, reward_weights=reward_weights
            )
            env = ss.observation_lambda_v0(
                env, lambda obs, _space: nav_features(obs), lambda _space: space
            )
            env = ss.black_death_v3(env)
            return ss.pettingzoo_env_to_vec_env_v1(env)

        return build

    fns = [one(s) for s in scenarios]
    first = fns[0]()
    vec = ConcatVecEnv([lambda: first, *fns[1:]], first.observation_space, first.action_space)
    return VecMonitor(sb3_vec_env(vec))


def _seeded_wrapper_class() -> type:
    from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper

    class SeededWrapper(SB3VecEnvWrapper):
        """SuperSuit's SB3 wrapper with the ``seed`` SB3 calls (ConcatVecEnv 3.11 has none):
        the seed is kept and passed to the next reset, SB3's own VecEnv semantics."""

        _pending_seed: int | None = None

        def seed(self, seed: int | None = None) -> list[int | None]:
            self._pending_seed = seed
            return [seed] * self.num_envs

        def reset(self, seed: int | None = None, options: Any = None) -> np.ndarray:
            seed = seed if seed is not None else self._pending_seed
            self._pending_seed = None
            observations, self.reset_infos = self.venv.reset(seed=seed, options=options)
            return observations

    return SeededWrapper


def sb3_vec_env(vec: Any) -> Any:
    """A SuperSuit vector env (``ConcatVecEnv``) as an SB3 ``VecEnv`` that accepts ``seed``.

    The one helper for ``PPO(seed=...)`` (or any SB3 algorithm's seed) on SuperSuit's vector
    envs: SB3 seeds its env by calling ``VecEnv.seed``, which SuperSuit's ``ConcatVecEnv``
    lacks; this wrapper keeps the seed and passes it to the next reset.

    Example:
        >>> import supersuit as ss, semnav_env
        >>> from stable_baselines3 import PPO
        >>> par = semnav_env.parallel_env("scenario1", max_cycles=20)
        >>> vec = ss.pettingzoo_env_to_vec_env_v1(ss.black_death_v3(par))
        >>> venv = sb3_vec_env(ss.concat_vec_envs_v1(vec, 1, num_cpus=0))
        >>> PPO("MlpPolicy", venv, n_steps=16, batch_size=16, seed=0, device="cpu").seed
        0
    """
    return _seeded_wrapper_class()(vec)


def evaluate(
    model: Any,
    scenarios: Sequence[str],
    runs: int,
    *,
    base_seed: int = 0,
) -> list[dict[str, Any]]:
    """Deterministic runs of ``model`` through the bench's loop; one summary row per scenario.

    Example:
        >>> from controllers.rl_navigation import load_model
        >>> evaluate(load_model(), ["scenario1"], 2)[0]["runs"]  # doctest: +SKIP
        2
    """
    import semnav_env
    from semnav_bench.rollout import run_episode

    rows = []
    for scenario in scenarios:
        env = semnav_env.parallel_env(scenario)
        policy = RLNavigationPolicy(model)
        recs = [
            run_episode(env, policy, seed=base_seed + k, scenario=scenario, configuration="rl")
            for k in range(runs)
        ]
        env.close()
        done = [r for r in recs if r.completed]
        agents_done = sum(len(r.completion_step) for r in recs)
        times = [t for r in done if (t := r.task_time_steps) is not None]  # all: completed
        rows.append(
            {
                "scenario": scenario,
                "runs": runs,
                "completed_runs": len(done),
                "completion_rate": len(done) / runs,
                "agents_reached_goal": agents_done / sum(len(r.agents) for r in recs),
                "collision_runs": sum(1 for r in recs if r.collisions),
                "agent_collision_runs": sum(
                    1 for r in recs if any(c["kind"] == "agent" for c in r.collisions)
                ),
                "task_time_steps": [min(times), float(np.mean(times)), max(times)]
                if times
                else None,
                "min_wall_clearance_m": float(min(r.min_wall_clearance_m for r in recs)),
            }
        )
    return rows


def _plot(csv_path: Path, png_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with csv_path.open() as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return
    t = [int(r["timesteps"]) / 1000.0 for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    ax[0].plot(t, [float(r["train_ep_return"]) for r in rows], label="train episode return")
    ax[0].set_xlabel("agent steps [thousands]")
    ax[0].set_ylabel("return per agent")
    ax[0].grid(alpha=0.3)
    ax[1].plot(t, [float(r["eval_completion"]) for r in rows], "o-", label="runs completed")
    ax[1].plot(
        t, [float(r["eval_collision_runs"]) for r in rows], "x--", label="runs with a collision"
    )
    ax[1].set_ylim(-0.05, 1.05)
    ax[1].set_xlabel("agent steps [thousands]")
    ax[1].set_ylabel("fraction of eval runs (scenario 1)")
    ax[1].legend()
    ax[1].grid(alpha=0.3)
    for a in ax:
        a.set_xlim(left=0)  # the curve starts at 0 steps (the untrained policy's evaluation)
    fig.suptitle("PPO navigation (parameter sharing), scenario 1 evaluation, seeds 10000+")
    fig.tight_layout()
    fig.savefig(png_path, dpi=110)
    plt.close(fig)


def sb3_tools(
    results: Path, *, eval_every: int, n_envs: int, max_cycles: int, eval_episodes: int
) -> tuple[Any, list[Any]]:
    """SB3's own logger and callbacks for a training run (:mod:`training.sb3_tools`), so its
    curves show in the usual tools.

    * logger: ``results/sb3/rl_navigation/progress.csv`` and, when ``tensorboard`` is
      installed, TensorBoard event files there (``tensorboard --logdir results/sb3``);
    * ``CheckpointCallback``: ``results/checkpoints/rl_navigation_<steps>_steps.zip`` every
      ``eval_every`` agent steps;
    * ``EvalCallback``: mean episode return of the deterministic policy on scenario 1 every
      ``eval_every`` agent steps (``results/eval/rl_navigation/evaluations.npz``,
      ``best_model.zip``).

    The completion-rate evaluation through the bench's loop (which picks the shipped model) logs
    into the same logger (``eval/completion``, ``eval/collision_runs``, ``eval/agents_goal``).
    """
    from training.sb3_tools import sb3_callbacks, sb3_logger

    callbacks = sb3_callbacks(
        results,
        "rl_navigation",
        every=eval_every // n_envs,  # SB3 counts callback calls, one per vector step
        eval_env=make_vec_env(["scenario1"], max_cycles=max_cycles),
        eval_episodes=eval_episodes,
    )
    return sb3_logger(results, "rl_navigation"), callbacks


def train(
    *,
    steps: int,
    seed: int,
    output: Path,
    results: Path,
    eval_every: int,
    eval_runs: int,
    smoke: bool = False,
) -> Path:
    """Train PPO; save the best checkpoint (scenario-1 completion) to ``output``.

    SB3's logger (CSV, TensorBoard when installed), ``CheckpointCallback`` and ``EvalCallback``
    run alongside (:func:`sb3_tools`); ``results/rl_navigation.csv`` / ``.png`` keep the
    completion curve of the bench's loop.

    Example:
        >>> train(steps=256, seed=0, output=Path("/tmp/nav.zip"), results=Path("/tmp/r"),
        ...       eval_every=256, eval_runs=1, smoke=True)  # doctest: +SKIP
    """
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList

    torch.set_num_threads(1)
    torch.manual_seed(seed)
    max_cycles = 40 if smoke else 400
    venv = make_vec_env(TRAIN_SCENARIOS[:1] if smoke else TRAIN_SCENARIOS, max_cycles=max_cycles)
    n_steps = 64 if smoke else 512
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=n_steps,
        batch_size=min(512, n_steps * venv.num_envs),
        n_epochs=1 if smoke else 10,
        learning_rate=3e-4,
        gamma=0.99,
        gae_lambda=0.95,
        clip_range=0.2,
        ent_coef=0.0,
        policy_kwargs={"net_arch": [64, 64]},
        device="cpu",
        verbose=0,
        seed=seed,
    )
    results.mkdir(parents=True, exist_ok=True)
    output.parent.mkdir(parents=True, exist_ok=True)
    csv_path = results / "rl_navigation.csv"
    fields = [
        "timesteps",
        "wall_s",
        "train_ep_return",
        "eval_completion",
        "eval_collision_runs",
        "eval_agents_goal",
    ]
    sink = csv_path.open("w", newline="")
    writer = csv.DictWriter(sink, fieldnames=fields)
    writer.writeheader()
    start = time.perf_counter()
    best = {"completion": -1.0, "goal": -1.0}

    class Eval(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.next_eval = eval_every

        def _on_training_start(self) -> None:
            self._evaluate()  # the untrained policy: the curve's first point

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next_eval:
                self.next_eval += eval_every
                self._evaluate()
            return True

        def _evaluate(self) -> None:
            row = evaluate(self.model, ["scenario1"], eval_runs, base_seed=10_000)[0]
            eps = [e["r"] for e in self.model.ep_info_buffer or ()]
            writer.writerow(
                {
                    "timesteps": self.num_timesteps,
                    "wall_s": round(time.perf_counter() - start, 1),
                    "train_ep_return": float(np.mean(eps)) if eps else 0.0,
                    "eval_completion": row["completion_rate"],
                    "eval_collision_runs": row["collision_runs"] / eval_runs,
                    "eval_agents_goal": row["agents_reached_goal"],
                }
            )
            sink.flush()
            for key, value in (
                ("eval/completion", row["completion_rate"]),
                ("eval/collision_runs", row["collision_runs"] / eval_runs),
                ("eval/agents_goal", row["agents_reached_goal"]),
            ):
                self.logger.record(key, value)
            score = (row["completion_rate"], row["agents_reached_goal"])
            if score >= (best["completion"], best["goal"]):
                best["completion"], best["goal"] = score
                self.model.save(output)
            print(
                f"[{time.perf_counter() - start:7.1f}s] {self.num_timesteps} steps: "
                f"completion {row['completion_rate']:.2f} goal {row['agents_reached_goal']:.2f}"
                f" collisions {row['collision_runs']}/{eval_runs}",
                flush=True,
            )

    logger, sb3_callbacks = sb3_tools(
        results,
        eval_every=eval_every,
        n_envs=venv.num_envs,
        max_cycles=max_cycles,
        eval_episodes=max(1, eval_runs),
    )
    model.set_logger(logger)
    model.learn(total_timesteps=steps, callback=CallbackList([Eval(), *sb3_callbacks]))
    sink.close()
    if best["completion"] < 0:  # no evaluation happened (tiny smoke run)
        model.save(output)
    _plot(csv_path, results / "rl_navigation.png")
    venv.close()
    print(
        f"trained {steps} steps in {time.perf_counter() - start:.0f} s; best completion "
        f"{best['completion']:.2f}; model -> {output}"
    )
    return output


def main(argv: Sequence[str] | None = None) -> None:
    """Command line: train (default) or ``--evaluate`` a model."""
    p = argparse.ArgumentParser(
        prog="python -m training.navigation", description=__doc__.splitlines()[0]
    )
    p.add_argument("--steps", type=int, default=1_500_000, help="agent steps (all slots)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--output",
        type=Path,
        default=None,
        help=f"model file (default: {MODEL_OUT}; --evaluate: the shipped model)",
    )
    p.add_argument(
        "--results",
        type=Path,
        default=None,
        help=f"folder for the curve and evaluation (default: {RESULTS_DIR})",
    )
    add_update_flag(p, "model and curves (controllers/models/rl_navigation.zip, results/training)")
    p.add_argument("--eval-every", type=int, default=50_000)
    p.add_argument("--eval-runs", type=int, default=10)
    p.add_argument("--smoke", action="store_true", help="a few hundred steps, tiny episodes")
    p.add_argument("--evaluate", action="store_true", help="evaluate --output, do not train")
    p.add_argument("--runs", type=int, default=25)
    p.add_argument(
        "--scenarios", nargs="+", default=["scenario1", "scenario2", "scenario3", "scenario4"]
    )
    args = p.parse_args(argv)
    update = args.update_committed
    args.results = choose_output(
        args.results, default=RESULTS_DIR, committed="results/training", update_committed=update
    )
    if args.evaluate:
        from controllers.rl_navigation import load_model

        # Evaluating only reads the model: the shipped one unless told otherwise.
        args.output = args.output if args.output is not None else DEFAULT_MODEL

        rows = evaluate(load_model(args.output), args.scenarios, args.runs)
        args.results.mkdir(parents=True, exist_ok=True)
        (args.results / "rl_navigation_eval.json").write_text(json.dumps(rows, indent=1))
        for r in rows:
            print(json.dumps(r))
        return
    args.output = choose_output(
        args.output, default=MODEL_OUT, committed=DEFAULT_MODEL, update_committed=update
    )
    if args.smoke:
        args.steps, args.eval_every, args.eval_runs = 256, 256, 1
    train(
        steps=args.steps,
        seed=args.seed,
        output=args.output,
        results=args.results,
        eval_every=args.eval_every,
        eval_runs=args.eval_runs,
        smoke=args.smoke,
    )


if __name__ == "__main__":
    main()
