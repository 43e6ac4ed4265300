"""Benchmark of the semantic MPC: reconfiguration and solve times, fast vs paper formulation.

Run ``python benchmarks/bench_mpc.py`` (``--quick`` for a short run, ``--env`` to add closed-loop
episodes on the real scenarios when ``semnav_env.parallel_env`` is available).

It prints, in one process:

* reconfiguration time (Algorithm 1 queries + coordination + problem set-up) with a warm problem
  cache, next to a rebuild from scratch (compiling the NLP), and their ratio;
* solve time per control step (max over sets and sum) for ``always`` with four agents at an
  intersection, for the fast and the paper formulation, and their ratio;
* the issue's figures: solve time median/max for ``always`` in scenario 4 and ``dynamic`` in
  scenario 3 on the env (one seed with ``--quick``, ``--seeds`` otherwise);
* optional env episodes: completion steps, collisions, solve times.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controllers.mpc.formulations import CompiledProblem, ProblemCache
from controllers.mpc.params import MPCConfig
from controllers.mpc.sandbox import intersection_case, run_closed_loop
from controllers.mpc.semantic_mpc import SemanticMPC


def _fmt(xs: list[float], scale: float = 1e3) -> str:
    if not xs:
        return "n/a"
    a = np.asarray(xs) * scale
    return f"median {np.median(a):7.1f}  mean {a.mean():7.1f}  max {a.max():7.1f}  (n={len(a)})"


def bench_reconfiguration(view_factory, repeats: int = 20) -> dict:
    """Warm-cache reconfiguration vs rebuild from scratch, for ``always`` and ``dynamic``."""
    out = {}
    for coord in ("always", "dynamic"):
        view = view_factory()
        mpc = SemanticMPC(coordination=coord)
        mpc.reset(view)
        mpc.predict({}, view)  # compiles the shapes once
        warm = []
        for _ in range(repeats):
            mpc._key = None  # force a reconfiguration
            mpc._setup_cache.clear()  # include Algorithm 1's query for every agent
            t0 = time.perf_counter()
            mpc._maybe_reconfigure(view, tuple(sorted(view.agents)))
            warm.append(time.perf_counter() - t0)
        cold = []
        for _ in range(3):
            shapes = [mpc._shape(sorted(s)) for s in mpc.sets]
            t0 = time.perf_counter()
            mpc._setup_cache.clear()
            mpc._key = None
            mpc._maybe_reconfigure(view, tuple(sorted(view.agents)))
            for sh in shapes:
                CompiledProblem(sh, mpc.config, mpc.cache.robot)  # rebuild the NLP + solver
            cold.append(time.perf_counter() - t0)
        out[coord] = (warm, cold)
        ratio = np.median(cold) / np.median(warm)
        print(f"reconfiguration {coord:8s} warm cache: {_fmt(warm)} ms")
        print(f"reconfiguration {coord:8s} rebuild   : {_fmt(cold)} ms   ratio {ratio:7.0f}x")
    return out


def bench_solve(view_factory, formulation: str, coordination: str, steps: int) -> dict:
    view = view_factory()
    mpc = SemanticMPC(coordination=coordination, formulation=formulation)
    res = run_closed_loop(mpc, view, max_steps=steps)
    tel = res["telemetry"][1:]  # step 0 includes the cold start
    mx = [t["solve_time_max_s"] for t in tel]
    sm = [t["solve_time_sum_s"] for t in tel]
    status = Counter(s for t in tel for s in t["status"].values())
    print(
        f"solve {formulation:5s} {coordination:8s} max-over-sets: {_fmt(mx)} ms | sum: "
        f"{_fmt(sm)} ms | status {dict(status)} | collisions {len(res['collisions'])}"
    )
    return {"max": mx, "sum": sm, "result": res}


def run_env(scenario: str, coordination: str, seed: int, formulation: str = "fast") -> dict:
    import semnav_env

    env = semnav_env.parallel_env(scenario)
    obs, infos = env.reset(seed=seed)
    view = env.world_view
    mpc = SemanticMPC(coordination=coordination, formulation=formulation)
    mpc.reset(view)
    done_at: dict[str, int] = {}
    collisions = []
    solve, conf, nsets, setsize = [], [], [], []
    statuses: Counter = Counter()
    step = 0
    while env.agents:
        actions, tel = mpc.predict(obs, view)
        obs, _rew, term, _trunc, infos = env.step(actions)
        step += 1
        solve.append(tel["solve_time_max_s"])
        if tel["config_time_s"] is not None and step > 1:
            conf.append(tel["config_time_s"])
        nsets.append(len(tel["sets"]))
        setsize.append(np.mean([len(s) for s in tel["sets"]]))
        statuses.update(tel["status"].values())
        for a, info in infos.items():
            collisions += [c for c in info.get("collisions", [])]
            if term.get(a) and info.get("reached_goal", False):
                done_at.setdefault(a, step)
    env.close()
    return {
        "scenario": scenario,
        "coordination": coordination,
        "seed": seed,
        "steps": step,
        "done": done_at,
        "n_agents": len(view.possible_agents),
        "collisions": collisions,
        "solve": solve,
        "conf": conf,
        "status": statuses,
        "sets": (np.mean(nsets), np.mean(setsize)),
    }


class _SolveLog:
    """Every CompiledProblem.solve of a run: IPOPT return status, iterations, CPU and wall."""

    def __init__(self) -> None:
        from controllers.mpc.formulations.base import CompiledProblem

        self.rows: list[tuple[str, int, float, float, str]] = []
        self._cls, self._orig = CompiledProblem, CompiledProblem.solve
        log = self

        def solve(prob, inp, warm=None, max_qp=None):
            c = time.process_time()
            sol = log._orig(prob, inp, warm, max_qp)
            cpu = time.process_time() - c
            log.rows.append((sol.solver_status, sol.iterations, cpu, sol.solve_time_s, sol.status))
            return sol

        CompiledProblem.solve = solve

    def close(self) -> None:
        self._cls.solve = self._orig

    def summary(self) -> str:
        if not self.rows:
            return "no solves"
        st = Counter(r[0] for r in self.rows)
        it = np.array([r[1] for r in self.rows])
        cpu = np.array([r[2] for r in self.rows]) * 1e3
        wall = np.array([r[3] for r in self.rows]) * 1e3
        return (
            f"{len(self.rows)} solves {dict(st)}; iterations median {np.median(it):.0f} max "
            f"{it.max()}; CPU median {np.median(cpu):.0f} max {cpu.max():.0f} ms; wall median "
            f"{np.median(wall):.0f} ms"
        )


PAPER_VARIANTS = (
    "paper",
    "paper+tuned",
    "paper+tuned+traffic",
    "paper+tuned+stage",
    "paper+tuned+traffic+stage",
)


def paper_diagnosis(steps: int, variants: tuple[str, ...] = PAPER_VARIANTS) -> None:
    """Issue 15's figures for the paper formulation on the sandbox's 4-agent intersection
    (``always``): per variant, IPOPT's return statuses, iterations and CPU per solve in closed
    loop; the cold first problem's initial guess, scaling and linear solver; do-mpc's time and
    optimum on the same problem."""
    from controllers.mpc.sandbox import run_closed_loop

    print(f"closed loop, sandbox intersection, always, {steps} steps (CPU: this process)")
    for form in variants:
        log = _SolveLog()
        try:
            res = run_closed_loop(
                SemanticMPC(coordination="always", formulation=form),
                intersection_case(),
                max_steps=steps,
            )
        finally:
            log.close()
        print(
            f"  {form:26s} done {len(res['done'])}/4 in {res['steps']} steps, collisions "
            f"{len(res['collisions'])}: {log.summary()}"
        )
    _cold_problem_figures()


def _cold_problem_figures() -> None:

    view = intersection_case()

    def problem(form: str, ipopt_options: dict | None = None):
        changes: dict[str, dict] = {"shapes": {"precompile": False}}
        if ipopt_options is not None:
            changes["paper_ipopt"] = {"options": ipopt_options}
        mpc = SemanticMPC(
            coordination="always", formulation=form, config=MPCConfig.from_dict(changes)
        )
        mpc.reset(view)
        mpc.predict({}, view)
        names = sorted(view.agents)
        states = view.states()
        shape = mpc._shape(names)
        guesses = [mpc._guess(a, states[a])[:2] for a in names]
        inp = mpc._inputs(names, shape, states, guesses, [g[0][:, :2] for g in guesses])
        return mpc.cache.get(shape), inp

    def solve(prob, inp) -> tuple:
        c = time.process_time()
        sol = prob.solve(inp)
        return sol, (time.process_time() - c) * 1e3

    print("cold first problem of the 4-agent set (one solve each, CPU of this process):")
    prob, inp = problem("paper")
    sol, cpu = solve(prob, inp)
    print(
        f"  paper: {sol.solver_status}, {sol.iterations} iterations, {cpu:.0f} ms CPU, "
        f"{prob.layout.n_w} variables, {prob.lbg.size} constraints"
    )
    # The initial guess: how far the hyperplanes and the trajectory move to the optimum.
    w0 = prob.bounds_and_guess(inp)[2]
    lay = prob.layout
    hyp = np.concatenate(
        [np.r_[lay.sl(n, i)] for i in range(prob.shape.n_agents) for n in ("ax", "ay", "b")]
    )
    traj = np.concatenate([np.r_[lay.sl("x", i)] for i in range(prob.shape.n_agents)])
    nlp_g = prob.solver.get_function("nlp_g")
    p = prob.pack(inp)

    def viol(w: np.ndarray) -> float:
        g = np.asarray(nlp_g(x=w, p=p)["g"]).reshape(-1)
        return float(np.max(np.r_[prob.lbg - g, g - prob.ubg, 0.0]))

    print(
        f"  initial guess: constraint violation {viol(w0):.3g} (solution {viol(sol.w):.2g}); "
        f"max change to the optimum: hyperplanes {np.abs(sol.w - w0)[hyp].max():.3g}, "
        f"states {np.abs(sol.w - w0)[traj].max():.3g}"
    )
    for label, opts in (
        ("scaling none", {"nlp_scaling_method": "none"}),
        ("linear solver spral", {"linear_solver": "spral"}),
    ):
        pr, ip = problem("paper", ipopt_options=opts)
        s2, c2 = solve(pr, ip)
        print(f"  paper, {label}: {s2.solver_status}, {s2.iterations} iterations, {c2:.0f} ms CPU")
    pt, it_ = problem("paper+tuned")
    s3, c3 = solve(pt, it_)
    print(f"  paper+tuned: {s3.solver_status}, {s3.iterations} iterations, {c3:.0f} ms CPU")
    try:
        from controllers.mpc.dompc_reference import solve_with_dompc
    except ImportError as exc:
        print(f"  do-mpc: not installed ({exc})")
        return
    ref = solve_with_dompc(prob, inp)
    cost, v = ref["cost_at_ours"](sol)
    print(
        f"  do-mpc (same problem, same guess): {ref['status']}, {ref['iterations']} iterations, "
        f"make_step CPU {ref['solve_cpu_s'] * 1e3:.0f} ms (wall "
        f"{ref['solve_time_s'] * 1e3:.0f} ms); objective {ref['cost']:.6f}, ours "
        f"{cost:.6f} (violation {v:.1g}); max position difference "
        f"{np.abs(ref['x'][..., :2] - sol.x[..., :2]).max():.2g} m"
    )
    print(f"  ours / do-mpc CPU: {cpu / (ref['solve_cpu_s'] * 1e3):.2f}")


def paper_tables(paper_results: Path, fast_results: Path) -> str:
    """Tables II–VI with three figures per cell: the paper's, ours with the paper formulation
    (``<coordination>/paper`` records), ours with ``fast`` (``<coordination>`` records)."""
    from semnav_bench.metrics import cell_metrics
    from semnav_bench.report import PAPER
    from semnav_bench.sweep import load_records

    def cells(results: Path) -> dict:
        groups: dict = {}
        for r in load_records(results):
            groups.setdefault((r.scenario, r.configuration), []).append(r)
        return {k: cell_metrics(v) for k, v in groups.items()}

    ours_p, ours_f = cells(paper_results), cells(fast_results)
    coords = ("always", "dynamic", "never")
    scen = sorted({s for s, _ in ours_p} | {s for s, _ in ours_f})

    def stat(st, scale=1.0, fmt="{:.0f}") -> str:
        if st is None or not st.n:
            return "–"
        return "/".join(fmt.format(v * scale) for v in (st.min, st.avg, st.max))

    def fig(name: str, paper_fn, ours_fn) -> str:
        head = "| scenario | " + " | ".join(f"{c}: paper's · ours paper · fast" for c in coords)
        lines = [f"**{name}**", "", head + " |", "|---|" + "---|" * len(coords)]
        for sc in scen:
            row = []
            for c in coords:
                pp = PAPER.get((sc, c))
                a = ours_p.get((sc, f"{c}/paper"))
                b = ours_f.get((sc, c))
                three = (paper_fn(pp) if pp else "–", ours_fn(a) if a else "–")
                row.append(" · ".join((*three, ours_fn(b) if b else "–")))
            lines.append(f"| {sc} | " + " | ".join(row) + " |")
        return "\n".join(lines)

    runs = ", ".join(
        f"{s} {c}: {m.runs}" for (s, c), m in sorted(ours_p.items()) if c.endswith("/paper")
    )
    out = [
        f"Runs per /paper cell: {runs}. fast cells: {fast_results}.",
        "",
        fig(
            "Table II: failed runs, infeasible / collision (fast and paper: of the runs above)",
            lambda p: f"{p['fail'][0]}/{p['fail'][1]} of 25",
            lambda m: f"{m.infeasible_runs}/{m.collision_runs} of {m.runs}",
        ),
        "",
        fig(
            "Table III: task completion time [steps], min/avg/max",
            lambda p: "/".join(f"{v:g}" for v in p["task"]),
            lambda m: stat(m.task_time_steps),
        ),
        "",
        fig(
            "Table IV: MPC solve time per step, max over sets [ms], min/avg/max",
            lambda p: "/".join(f"{v:g}" for v in p["mpc"]),
            lambda m: stat(m.solve_time_s, 1e3),
        ),
        "",
        fig(
            "Table V: configuration time [ms], min/avg/max",
            lambda p: "/".join(f"{v * 1e3:g}" for v in p["conf"]),
            lambda m: stat(m.config_time_s, 1e3, "{:.1f}"),
        ),
        "",
        fig(
            "Table VI: sets / set size",
            lambda p: f"{p['sets'][0]:g}/{p['sets'][1]:g}",
            lambda m: f"{m.set_count:.1f}/{m.set_size:.1f}",
        ),
        "",
        fig(
            "Beyond the paper: completed runs; failed solves per step",
            lambda p: "–",
            lambda m: f"{m.completed_runs}/{m.runs}; {100 * m.failed_solve_fraction:.1f}%",
        ),
    ]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps")
    ap.add_argument("--env", action="store_true", help="closed-loop episodes on the scenarios")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--no-paper", action="store_true", help="skip the paper formulation")
    ap.add_argument("--no-targets", action="store_true", help="skip the issue's env figures")
    ap.add_argument(
        "--paper-diagnosis",
        type=int,
        metavar="STEPS",
        help="only issue 15's figures of the paper formulation (closed loop of STEPS steps)",
    )
    ap.add_argument(
        "--paper-tables",
        nargs=2,
        type=Path,
        metavar=("PAPER_RESULTS", "FAST_RESULTS"),
        help="only Tables II-VI with the paper's, ours /paper and ours fast figures per cell",
    )
    args = ap.parse_args(argv)
    if args.paper_tables:
        print(paper_tables(*args.paper_tables))
        return
    if args.paper_diagnosis:
        paper_diagnosis(args.paper_diagnosis)
        return
    steps = 40 if args.quick else 80
    import platform

    print(
        f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}"
    )
    print(f"config: {MPCConfig()}")
    bench_reconfiguration(intersection_case)
    fast = bench_solve(intersection_case, "fast", "always", steps)
    bench_solve(intersection_case, "fast", "never", steps)
    if not args.no_paper:
        paper = bench_solve(intersection_case, "paper", "always", min(steps, 30))
        r = np.median(paper["max"]) / np.median(fast["max"])
        print(f"paper/fast median solve-time ratio (always, 4 agents): {r:.1f}x")
    if not args.no_targets:
        # The issue's figures: solve time per step (max over sets) on the real scenarios,
        # against the targets (always/scenario4 median <= 30 ms, max <= 150 ms; dynamic/scenario3
        # median <= 10 ms; every step <= 250 ms). Step 0 (cold start) is included.
        for scen, coord, med_t, max_t in (
            ("scenario4", "always", 30.0, 150.0),
            ("scenario3", "dynamic", 10.0, 250.0),
        ):
            sv: list[float] = []
            for seed in range(1 if args.quick else args.seeds):
                r = run_env(scen, coord, seed)
                sv += r["solve"]
                print(
                    f"target {scen} {coord:8s} seed {seed}: done {len(r['done'])}/{r['n_agents']}"
                    f" at {max(r['done'].values(), default=None)}, collisions "
                    f"{len(r['collisions'])}, status {dict(r['status'])}"
                )
            a = np.asarray(sv) * 1e3
            print(
                f"target {scen} {coord:8s} solve median {np.median(a):6.1f} ms (<= {med_t:.0f}) "
                f"max {a.max():6.1f} ms (<= {max_t:.0f})"
            )
    if args.env:
        plan = [
            ("scenario1", "dynamic"),
            ("scenario2", "always"),
            ("scenario2", "dynamic"),
            ("scenario3", "dynamic"),
            ("scenario4", "always"),
            ("scenario4", "dynamic"),
        ]
        for scen, coord in plan:
            for seed in range(args.seeds):
                t0 = time.perf_counter()
                r = run_env(scen, coord, seed)
                done = len(r["done"])
                print(
                    f"{scen} {coord:8s} seed {seed}: done {done}/{r['n_agents']} at "
                    f"{max(r['done'].values(), default=None)} steps (episode {r['steps']}), "
                    f"collisions {len(r['collisions'])}, solve {_fmt(r['solve'])} ms, "
                    f"config {_fmt(r['conf'])} ms, sets {r['sets'][0]:.1f}/{r['sets'][1]:.1f}, "
                    f"status {dict(r['status'])}, wall {time.perf_counter() - t0:.0f} s"
                )
    _ = ProblemCache


if __name__ == "__main__":
    main()
