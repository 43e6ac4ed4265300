"""Train the ``learned`` coordination strategy: PPO over pair decisions, semantic MPC in the loop.

The learning problem is a parameter-shared multi-agent one whose *agents are pairs of robots*:
:class:`PairCoordinationEnv` is a PettingZoo ``ParallelEnv`` with one slot per pair (padded to
``max_robots``). One env step = one control step of the whole fleet:

1. every pair slot observes its :data:`controllers.learned.PAIR_FEATURES`;
2. its action (``Discrete(2)``) says coordinate or not; accepted pairs are closed transitively
   into a partition (:func:`controllers.learned.closure`);
3. the semantic MPC solves one problem per set of that partition (``fast`` formulation, the
   bench's default) and the robot env steps;
4. each pair's reward trades safety and progress against the cost of coordinating::

       r_ij = w_p (progress_i + progress_j) / 2  -  w_c [i and j touched]
              -  w_s [i, j in one set] (|S_ij| - 1)  -  w_f [a solve of i's or j's set failed]

   The set-size term is the price of coordination (a joint problem of n robots costs about n
   times one robot's solve and more: the measured solve time grows with the set's size); it is
   deterministic, unlike wall-clock solve times on a shared machine.

SuperSuit turns the pair env into an SB3 vector env (``pettingzoo_env_to_vec_env_v1``; all
slots stay alive until the episode ends, padding slots observe zeros, get reward 0) and PPO
trains one small MLP shared by all pairs, so the result runs on any fleet size. The policy head
is exported to ``out/models/coordination.npz`` (NumPy inference in the strategy; ``--output``
elsewhere, ``--update-committed`` over the shipped ``controllers/models/coordination.npz``), the
curves to ``out/training`` (``--results``; committed: ``results/training``).

Training logs through SB3's own tools (:mod:`training.sb3_tools`, shared with
``training.navigation``): its logger (``<results>/sb3/coordination/progress.csv``, TensorBoard
when installed) gets SB3's rollout and train values and each robot episode's figures
(``fleet/collision``, ``fleet/completed``, ``fleet/solve_mean_ms``, ``fleet/set_size_mean``,
``fleet/failures``, averaged per update); ``CheckpointCallback`` saves
``<results>/checkpoints/coordination_<steps>_steps.zip`` and ``EvalCallback`` evaluates the
deterministic policy on a second pair env (same scenarios, its own robot episodes) every
``--eval-every`` fleet steps (``<results>/eval/coordination/``). ``coordination.csv`` keeps one
row per training episode for the committed curve picture.

Usage::

    python -m training.coordination --steps 40000 --max-minutes 11 --warm-episodes 1
    python -m training.coordination --smoke                  # a few hundred steps

Measured on this machine (2 cores shared with other jobs): about 12-20 fleet steps/s on
scenarios 3-4 (4 robots: 6 pair samples per fleet step).
"""

from __future__ import annotations

import argparse
import csv
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from controllers.learned import (
    DEFAULT_WEIGHTS,
    N_FEATURES,
    PAIR_FEATURES,
    PairFeatures,
    closure,
)
from semnav_bench.outputs import OUT, add_update_flag, choose_output
from semnav_env.api import SolveStatus, WorldView

RESULTS_DIR = OUT / "training"  # default; the committed curves are in results/training
WEIGHTS_OUT = OUT / "models" / "coordination.npz"  # default; the shipped one is DEFAULT_WEIGHTS
TRAIN_SCENARIOS = ("scenario3", "scenario4")


class _GivenPartition:
    """A per-step strategy that returns whatever partition the training env set last."""

    name, per_step, shares_grants = "given", True, True

    def __init__(self) -> None:
        self.partition: tuple[frozenset[str], ...] = ()

    def __call__(self, view: WorldView) -> tuple[frozenset[str], ...]:
        return self.partition


class PairCoordinationEnv(ParallelEnv):
    """Pairs of robots as agents: each decides per control step whether its two robots join
    one MPC. See the module docstring for the reward.

    Args:
        scenarios: robot scenarios drawn at random (env generator) at each reset.
        max_robots: pair slots = ``max_robots * (max_robots - 1) / 2``.
        max_cycles: truncation of the robot episode, control steps.
        w_progress, w_collision, w_set, w_failure: reward weights (see module docstring).
        cache: a ``controllers.mpc.ProblemCache`` to share compiled solvers with another env
            (the evaluation env of :func:`train`).

    Example:
        >>> env = PairCoordinationEnv(["scenario3"], max_cycles=2)
        >>> obs, _ = env.reset(seed=0)
        >>> len(obs), obs["pair_0"].shape
        (6, (14,))
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": "semnav_pairs_v0",
        "render_modes": [],
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenarios: Sequence[str] = TRAIN_SCENARIOS,
        *,
        max_robots: int = 4,
        max_cycles: int = 250,
        w_progress: float = 1.0,
        w_collision: float = 5.0,
        w_set: float = 0.03,
        w_failure: float = 0.5,
        cache: Any = None,
    ) -> None:
        import semnav_env
        from controllers.mpc import SemanticMPC

        self.scenarios = tuple(scenarios)
        self.robot_envs = {
            s: semnav_env.parallel_env(s, max_cycles=max_cycles)
            for s in dict.fromkeys(self.scenarios)
        }
        for s, e in self.robot_envs.items():
            if len(e.possible_agents) > max_robots:
                raise ValueError(f"{s} has {len(e.possible_agents)} robots > max_robots")
        self.n_slots = max_robots * (max_robots - 1) // 2
        self.possible_agents = [f"pair_{k}" for k in range(self.n_slots)]
        self.agents: list[str] = []
        self.render_mode = None
        self._obs_space = spaces.Box(-3.0, 3.0, shape=(N_FEATURES,), dtype=np.float32)
        self._act_space = spaces.Discrete(2)
        self.w = (w_progress, w_collision, w_set, w_failure)
        self._given = _GivenPartition()
        # One MPC for the whole training run: its compiled problems (by shape) are reused.
        self.mpc = SemanticMPC(coordination=self._given, cache=cache)
        self.features = PairFeatures()
        self._rng = np.random.default_rng()
        self.env: Any = None
        self.episode_stats: list[dict[str, Any]] = []

    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Discrete:
        return self._act_space

    # -------------------------------------------------------------------------------- episode
    def reset(self, seed: int | None = None, options: Any = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        scenario = self.scenarios[int(self._rng.integers(len(self.scenarios)))]
        self.env = self.robot_envs[scenario]
        self.scenario = scenario
        self._robot_obs, _ = self.env.reset(seed=int(self._rng.integers(2**31)))
        self.view = self.env.world_view
        self.mpc.reset(self.view)
        self._coordinated: set[tuple[str, str]] = set()
        self.agents = list(self.possible_agents)
        self._stats: dict[str, Any] = {
            "scenario": scenario,
            "steps": 0,
            "collision_steps": 0,
            "solve_max_s": [],
            "set_size": [],
            "failures": 0,
            "reached": 0,
            "robots": len(self.env.possible_agents),
        }
        return self._observe(), {a: {} for a in self.agents}

    def _observe(self) -> dict[str, np.ndarray]:
        pairs, x = self.features(self.view, coordinated=self._coordinated)
        self._slot_pairs = pairs
        obs = {a: np.zeros(N_FEATURES, np.float32) for a in self.possible_agents}
        for k, _p in enumerate(pairs):
            obs[self.possible_agents[k]] = np.clip(x[k], -3.0, 3.0)
        return obs

    def step(self, actions: dict[str, Any]):
        w_p, w_c, w_s, w_f = self.w
        robots = tuple(self.view.agents)
        pairs = self._slot_pairs
        chosen = [p for k, p in enumerate(pairs) if int(actions[self.possible_agents[k]]) == 1]
        partition = closure(robots, chosen)
        self._given.partition = partition
        set_of = {a: s for s in partition for a in s}
        robot_actions, tel = self.mpc.predict(self._robot_obs, self.view)
        self._robot_obs, _r, _term, _trunc, infos = self.env.step(robot_actions)
        st = self._stats
        st["steps"] += 1
        times = tel.get("solve_time_s") or {}
        st["solve_max_s"].append(max(times.values(), default=0.0))
        st["set_size"].append(float(np.mean([len(s) for s in partition])) if partition else 1.0)
        failed_sets = {
            k for k, v in (tel.get("status") or {}).items() if SolveStatus.parse(v).failed
        }
        st["failures"] += len(failed_sets)
        touched: set[tuple[str, str]] = set()
        for a, info in infos.items():
            for c in info.get("collisions", ()):
                if c.get("kind") == "agent":
                    first, second = sorted((a, str(c["with"])))
                    touched.add((first, second))
            st["reached"] += int(bool(info.get("reached_goal")))
        st["collision_steps"] += int(bool(touched))
        progress = {a: float(infos[a]["reward_terms"]["progress"]) for a in infos}
        rewards = dict.fromkeys(self.possible_agents, 0.0)
        for k, (a, b) in enumerate(pairs):
            same = set_of[a] is set_of[b]
            size = len(set_of[a]) if same else 1
            key_a = "+".join(sorted(set_of[a]))
            key_b = "+".join(sorted(set_of[b]))
            fail = key_a in failed_sets or key_b in failed_sets
            rewards[self.possible_agents[k]] = (
                w_p * 0.5 * (progress.get(a, 0.0) + progress.get(b, 0.0))
                - w_c * float((a, b) in touched)
                - w_s * float(same) * (size - 1)
                - w_f * float(fail)
            )
        self._coordinated = {p for p in pairs if set_of[p[0]] is set_of[p[1]]}
        done = not self.env.agents
        truncated = done and self.env.world_view.step_count >= self.env.max_cycles
        if done:
            self.episode_stats.append(self._summary())
            obs = {a: np.zeros(N_FEATURES, np.float32) for a in self.possible_agents}
        else:
            obs = self._observe()
        terms = dict.fromkeys(self.possible_agents, done and not truncated)
        truncs = dict.fromkeys(self.possible_agents, truncated)
        if done:
            self.agents = []
        return obs, rewards, terms, truncs, {a: {} for a in self.possible_agents}

    def _summary(self) -> dict[str, Any]:
        st = self._stats
        return {
            "scenario": st["scenario"],
            "steps": st["steps"],
            "collision": int(st["collision_steps"] > 0),
            "completed": int(st["reached"] == st["robots"]),
            "solve_mean_ms": 1000.0 * float(np.mean(st["solve_max_s"]))
            if st["solve_max_s"]
            else 0.0,
            "set_size_mean": float(np.mean(st["set_size"])) if st["set_size"] else 1.0,
            "failures": st["failures"],
        }


def export_policy(model: Any, path: Path) -> None:
    """Write the PPO policy head (features -> hidden tanh layers -> logits) as ``.npz``."""
    policy = model.policy
    layers = [m for m in policy.mlp_extractor.policy_net if hasattr(m, "weight")]
    arrays: dict[str, np.ndarray] = {}
    for k, layer in enumerate(layers):
        arrays[f"W{k}"] = layer.weight.detach().cpu().numpy().astype(np.float32)
        arrays[f"b{k}"] = layer.bias.detach().cpu().numpy().astype(np.float32)
    arrays["Wout"] = policy.action_net.weight.detach().cpu().numpy().astype(np.float32)
    arrays["bout"] = policy.action_net.bias.detach().cpu().numpy().astype(np.float32)
    arrays["feature_names"] = np.array(PAIR_FEATURES)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **arrays)  # type: ignore[arg-type]  # numpy stubs: savez(file, *args, **kwds)


def _plot(csv_path: Path, png_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with csv_path.open() as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return

    def smooth(key: str, k: int = 10) -> tuple[np.ndarray, np.ndarray]:
        v = np.array([float(r[key]) for r in rows])
        t = np.array([int(r["fleet_steps"]) for r in rows])
        kern = np.ones(min(k, len(v))) / min(k, len(v))
        return t[len(kern) - 1 :], np.convolve(v, kern, mode="valid")

    fig, ax = plt.subplots(1, 3, figsize=(13, 3.5))
    for a, key, label in (
        (ax[0], "collision", "episodes with a collision"),
        (ax[0], "completed", "episodes completed"),
        (ax[1], "solve_mean_ms", "mean solve time per step [ms]"),
        (ax[2], "set_size_mean", "mean set size"),
        (ax[2], "return_per_pair", "return per pair / 10"),
    ):
        t, v = smooth(key)
        a.plot(t, v / 10.0 if key == "return_per_pair" else v, label=label)
    for a in ax:
        a.set_xlabel("fleet steps (MPC in the loop)")
        a.set_xlim(left=0)  # training starts at 0 fleet steps
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle(
        "learned coordination: PPO over pair decisions, scenarios 3-4 "
        "(stochastic policy, 10-episode moving average)"
    )
    fig.tight_layout()
    fig.savefig(png_path, dpi=110)
    plt.close(fig)


def make_vec_env(env: PairCoordinationEnv) -> Any:
    """The pair env as an SB3 vector env (one slot per pair)."""
    import supersuit as ss
    from stable_baselines3.common.vec_env import VecMonitor
    from supersuit.vector import ConcatVecEnv

    from training.navigation import sb3_vec_env

    vec = ss.pettingzoo_env_to_vec_env_v1(env)
    return VecMonitor(
        sb3_vec_env(ConcatVecEnv([lambda: vec], vec.observation_space, vec.action_space))
    )


def warm_start(
    model: Any,
    env: PairCoordinationEnv,
    *,
    episodes: int,
    confidence: float = 0.85,
    epochs: int = 300,
) -> dict[str, float]:
    """Behaviour-clone the paper's Algorithm 2 (``dynamic``) into the policy, softly.

    Runs ``episodes`` robot episodes in which each pair's action is what ``dynamic`` decides
    (same set), then fits the policy's logits to those labels smoothed to ``confidence`` (so
    PPO keeps exploring). RL then starts from a safe rule and learns which of its
    coordinations it can drop, instead of discovering from scratch that robots collide.
    """
    import torch

    from controllers.coordination import Dynamic

    rule = Dynamic(horizon=env.mpc.config.horizon.coordination)
    xs, ys = [], []
    for e in range(episodes):
        obs, _ = env.reset(seed=10_000 + e)
        while True:
            part = rule(env.view)
            same = [any(a in s and b in s for s in part) for a, b in env._slot_pairs]
            acts = {slot: 0 for slot in env.possible_agents}
            for k, flag in enumerate(same):
                acts[env.possible_agents[k]] = int(flag)
                xs.append(obs[env.possible_agents[k]])
                ys.append(float(flag))
            obs, _r, terms, truncs, _i = env.step(acts)
            if all(terms.values()) or all(truncs.values()):
                st = env.episode_stats[-1]
                print(
                    f"warm start episode {e}: {st['scenario']} {st['steps']} steps, "
                    f"collision {st['collision']}, completed {st['completed']}",
                    flush=True,
                )
                break
    env.episode_stats.clear()
    x = torch.as_tensor(np.array(xs), dtype=torch.float32)
    y = torch.as_tensor(np.array(ys), dtype=torch.float32)
    target = torch.stack([1 - y, y], dim=1) * (2 * confidence - 1) + (1 - confidence)
    params = [
        *model.policy.mlp_extractor.policy_net.parameters(),
        *model.policy.action_net.parameters(),
    ]
    opt = torch.optim.Adam(params, lr=3e-3)
    for _ in range(epochs):
        logits = model.policy.get_distribution(x).distribution.logits
        loss = -(target * torch.log_softmax(logits, dim=1)).sum(1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        logits = model.policy.get_distribution(x).distribution.logits
        agree = float(((logits[:, 1] > logits[:, 0]).float() == y).float().mean())
    print(
        f"warm start: {len(xs)} pair samples, {float(y.mean()):.2f} coordinated, "
        f"agreement with dynamic {agree:.3f}",
        flush=True,
    )
    return {"samples": float(len(xs)), "agreement": agree}


def train(
    *,
    steps: int,
    seed: int,
    output: Path,
    results: Path,
    scenarios: Sequence[str] = TRAIN_SCENARIOS,
    smoke: bool = False,
    warm_episodes: int = 4,
    max_minutes: float | None = None,
    eval_every: int = 5_000,
    eval_episodes: int = 2,
) -> Path:
    """Train PPO on pair decisions (``steps`` = fleet control steps) and export the policy head.

    SB3's logger, ``CheckpointCallback`` and ``EvalCallback`` (``eval_episodes`` robot episodes
    every ``eval_every`` fleet steps) run alongside (:mod:`training.sb3_tools`).

    Example:
        >>> train(steps=64, seed=0, output=Path("/tmp/c.npz"), results=Path("/tmp/r"),
        ...       smoke=True)  # doctest: +SKIP
    """
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList

    from controllers.mpc import MPCConfig, ProblemCache
    from semnav_env.robot import RobotParams
    from training.sb3_tools import sb3_callbacks, sb3_logger

    torch.set_num_threads(1)
    torch.manual_seed(seed)
    max_cycles = 20 if smoke else 250
    # One cache of compiled problems for the training and the evaluation env's MPC.
    cache = ProblemCache(MPCConfig(), RobotParams())
    env = PairCoordinationEnv(scenarios, max_cycles=max_cycles, cache=cache)
    venv = make_vec_env(env)
    n_steps = 16 if smoke else 128  # per slot: 6 slots x 128 = 768 pair samples per update
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=n_steps,
        batch_size=min(256, n_steps * venv.num_envs),
        n_epochs=1 if smoke else 10,
        learning_rate=1e-3 if not smoke else 3e-4,
        gamma=0.97,
        gae_lambda=0.9,
        ent_coef=0.01,
        policy_kwargs={"net_arch": [32, 32]},
        device="cpu",
        verbose=0,
        seed=seed,
    )
    if warm_episodes > 0:
        warm_start(model, env, episodes=1 if smoke else warm_episodes, epochs=20 if smoke else 300)
    else:
        # Start cautious: P(coordinate) ~ 0.2 per pair, else the closure of 6 random pairs
        # makes almost every step an all-robot set.
        with torch.no_grad():
            model.policy.action_net.bias[:] = torch.tensor([0.7, -0.7])  # type: ignore[operator]
    results.mkdir(parents=True, exist_ok=True)
    csv_path = results / ("coordination_smoke.csv" if smoke else "coordination.csv")
    fields = [
        "episode",
        "fleet_steps",
        "wall_s",
        "scenario",
        "steps",
        "collision",
        "completed",
        "solve_mean_ms",
        "set_size_mean",
        "failures",
        "return_per_pair",
    ]
    sink = csv_path.open("w", newline="")
    writer = csv.DictWriter(sink, fieldnames=fields)
    writer.writeheader()
    start = time.perf_counter()

    class Log(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.logged = 0

        def _on_step(self) -> bool:
            while self.logged < len(env.episode_stats):
                st = env.episode_stats[self.logged]
                eps = list(self.model.ep_info_buffer or ())[-env.n_slots :]
                self.logged += 1
                for key in ("collision", "completed", "solve_mean_ms", "set_size_mean"):
                    self.logger.record_mean(f"fleet/{key}", float(st[key]))
                self.logger.record_mean("fleet/failures", float(st["failures"]))
                writer.writerow(
                    {
                        "episode": self.logged,
                        "fleet_steps": self.num_timesteps // venv.num_envs,
                        "wall_s": round(time.perf_counter() - start, 1),
                        **st,
                        "return_per_pair": float(np.mean([e["r"] for e in eps])) if eps else 0.0,
                    }
                )
                sink.flush()
                print(
                    f"[{time.perf_counter() - start:7.1f}s] ep {self.logged} "
                    f"{st['scenario']} steps {st['steps']} coll {st['collision']} "
                    f"done {st['completed']} solve {st['solve_mean_ms']:.1f} ms "
                    f"set {st['set_size_mean']:.2f}",
                    flush=True,
                )
            # The wall-clock budget ends training at an update boundary's next step.
            return max_minutes is None or time.perf_counter() - start < 60.0 * max_minutes

    model.set_logger(sb3_logger(results, "coordination"))
    eval_env = PairCoordinationEnv(scenarios, max_cycles=max_cycles, cache=cache)
    tools = sb3_callbacks(
        results,
        "coordination",
        every=eval_every,  # one callback call per fleet step (one vector step of all slots)
        eval_env=make_vec_env(eval_env),
        eval_episodes=eval_episodes * eval_env.n_slots,  # SB3 counts every slot's episodes
    )
    model.learn(total_timesteps=steps * venv.num_envs, callback=CallbackList([Log(), *tools]))
    sink.close()
    export_policy(model, output)
    if not smoke:
        model.save(results / "coordination_ppo.zip")  # full model, to continue training
    _plot(csv_path, results / ("coordination_smoke.png" if smoke else "coordination.png"))
    venv.close()
    tools[1].eval_env.close()
    steps = model.num_timesteps // venv.num_envs
    print(f"trained {steps} fleet steps in {time.perf_counter() - start:.0f} s -> {output}")
    return output


def main(argv: Sequence[str] | None = None) -> None:
    """Command line of the trainer."""
    p = argparse.ArgumentParser(
        prog="python -m training.coordination", description=__doc__.splitlines()[0]
    )
    p.add_argument("--steps", type=int, default=20_000, help="fleet control steps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--output", type=Path, default=None, help=f"exported weights (default: {WEIGHTS_OUT})"
    )
    p.add_argument(
        "--results",
        type=Path,
        default=None,
        help=f"folder for the curves and full model (default: {RESULTS_DIR})",
    )
    add_update_flag(p, "weights and curves (controllers/models/coordination.npz, results/training)")
    p.add_argument("--scenarios", nargs="+", default=list(TRAIN_SCENARIOS))
    p.add_argument(
        "--warm-episodes",
        type=int,
        default=4,
        help="episodes of Algorithm 2 to behaviour-clone first (0: none)",
    )
    p.add_argument(
        "--max-minutes",
        type=float,
        default=None,
        help="stop training after this wall-clock time (the weights are exported)",
    )
    p.add_argument(
        "--eval-every",
        type=int,
        default=5_000,
        help="fleet steps between SB3 evaluations and checkpoints (default 5000)",
    )
    p.add_argument(
        "--eval-episodes", type=int, default=2, help="robot episodes per evaluation (default 2)"
    )
    p.add_argument("--smoke", action="store_true", help="a few hundred pair steps")
    args = p.parse_args(argv)
    update = args.update_committed
    args.output = choose_output(
        args.output, default=WEIGHTS_OUT, committed=DEFAULT_WEIGHTS, update_committed=update
    )
    args.results = choose_output(
        args.results, default=RESULTS_DIR, committed="results/training", update_committed=update
    )
    if args.smoke:
        args.steps, args.eval_every, args.eval_episodes = 48, 32, 1
    train(
        steps=args.steps,
        seed=args.seed,
        output=args.output,
        results=args.results,
        scenarios=args.scenarios,
        smoke=args.smoke,
        warm_episodes=args.warm_episodes,
        max_minutes=args.max_minutes,
        eval_every=args.eval_every,
        eval_episodes=args.eval_episodes,
    )


if __name__ == "__main__":
    main()
