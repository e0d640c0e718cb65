"""The real-time target at Np = 10: sqpkit's default against every peer at its strongest, on
both collision formulations (rows as constraints, and the soft penalty), in one run.

Every configuration runs the same seeded closed loop of the default scenario (``circle``, 5
robots, noise on) once per round, rounds interleaved over all configurations and both
formulations. Per run: the median and p95 of the per robot-step solve time (the solve call
only, problem building excluded), in wall-clock and in process CPU time, SQP iterations and
objective evaluations per robot-step (as each
solver counts them), formation RMS (mean over the followers, after the transient), fallbacks;
for sqpkit and CasADi also the median time in user functions and in the QP solver. Reported: the
median over the rounds, and each configuration's ratio to sqpkit's default of the same
formulation.

The CasADi peers are set up as an expert user would: one parametric SX NLP per robot structure,
built once before the timed solves and warm-started (multipliers) at every step; sqpmethod
with the Gauss-Newton Hessian through ``hess_lag`` and each QP solver of the casadi wheel
(qrqp, qpoases, hpipm, osqp, daqp); the fewest collision rows (or penalty terms) each step
needs (one solver per number of rows per horizon step, the smallest that holds the step's
rows); stopping rules matched to sqpkit's (:data:`bench.solvers.TUNED_TOLERANCES`); and the
same with every CasADi function compiled just in time (gcc -O3, compiled once per run before
the timed part). The previous bench set-up (qrqp, tolerances 1e-8, a row slot per other robot
and step) stays as a reference row.
"""

from __future__ import annotations

import sys
from typing import Any, Optional, Sequence

from . import study

#: (label, spec name) of sqpkit's per-robot solves (``solver.batch = false``) and SLSQP.
BASE = [
    ("sqpkit per robot (solver.batch = false): DAQP, BFGS, warm", "sqpkit-daqp-an-bfgs-warm"),
    ("sqpkit per robot: DAQP, Gauss-Newton, warm", "sqpkit-daqp-an-gn-warm"),
    ("sqpkit per robot: DAQP, exact Hessian (Newton), warm", "sqpkit-daqp-an-exact-warm"),
    ("SLSQP, forward differences (paper)", "slsqp-fd"),
    ("SLSQP, analytic gradient", "slsqp-an"),
    ("sqpmethod, previous bench set-up (qrqp, tol 1e-8, all row slots)", "sqpmethod-gn-warm"),
]
#: (label, spec name) of sqpkit's default: the robots' problems of a step solved as one batch
#: (``solver.batch``, on by default in the simulation since it can run there); the reference.
BATCHED = ("sqpkit default (batched, solver.batch): DAQP per robot block, BFGS per robot, warm",
           "sqpkit-daqp-an-bfgs-warm-batch")
#: (label, spec name) of the batch with each robot's exact Hessian (``solver.hessian = 'exact'``).
BATCHED_EXACT = ("sqpkit batched: DAQP per robot block, exact Hessian (Newton) per robot, warm",
                 "sqpkit-daqp-an-exact-warm-batch")
#: sqpmethod's QP solvers, all measured (``tuned`` configurations).
QPSOLS = ("qrqp", "qpoases", "hpipm", "osqp", "daqp")
#: QP solvers of the JIT-compiled sqpmethod (the compiled reference).
JIT_QPSOLS = ("qrqp", "daqp")
FORMULATIONS = ("constraint", "penalty")


def configurations(quick: bool = False) -> list[tuple[str, Any]]:
    """``(label, SolverSpec)`` of every configuration (CasADi ones when casadi is installed);
    ``quick``: one of each family, no JIT (its compilation alone takes seconds)."""
    from .solvers import SolverSpec, all_specs, casadi_available

    specs = all_specs()
    out = [(lab, specs[name]) for lab, name in BASE
           if specs.get(name) is not None]
    # the batched solves (dmpc's solver.batch): one sqpkit solve for all robots of a step; the
    # default first (the reference of every ratio)
    out.insert(0, (BATCHED[0], SolverSpec(BATCHED[1], "sqpkit", "analytic", "bfgs", "daqp",
                                           warm=True, batch=True)))
    out.insert(2, (BATCHED_EXACT[0], SolverSpec(BATCHED_EXACT[1], "sqpkit", "analytic",
                                                 "exact", "daqp", warm=True, batch=True)))
    if casadi_available():
        for qp in QPSOLS:
            out.append((f"sqpmethod, Gauss-Newton, {qp}, tuned",
                        SolverSpec(f"sqpmethod-{qp}-an-gn-warm-tuned", "sqpmethod", "analytic",
                                   "gn", qp, warm=True, tuned=True)))
        out.append(("IPOPT, exact Hessian, tuned",
                    SolverSpec("ipopt-an-exact-warm-tuned", "ipopt", "analytic", "exact",
                               warm=True, tuned=True)))
        for qp in JIT_QPSOLS:
            out.append((f"sqpmethod, Gauss-Newton, {qp}, tuned, JIT -O3",
                        SolverSpec(f"sqpmethod-{qp}-an-gn-warm-tuned-jit", "sqpmethod",
                                   "analytic", "gn", qp, warm=True, tuned=True, jit=True)))
    if quick:
        keep = (BATCHED[1], "sqpkit-daqp-an-bfgs-warm", "slsqp-an", "sqpmethod-gn-warm",
                "sqpmethod-daqp-an-gn-warm-tuned", "ipopt-an-exact-warm-tuned")
        out = [(lab, s) for lab, s in out if s.name in keep]
    return out


def _verdict(form: str, who: str, rows: list, ref_t: float, ref_c: float, ref_rms: float,
             failures: int) -> list[str]:
    """The target's lines for one sqpkit configuration ``who`` (its wall and CPU medians
    ``ref_t``, ``ref_c`` [s], its formation RMS [m]) against the strongest non-JIT and the
    fastest JIT-compiled sqpmethod of formulation ``form``."""
    out = []
    for kind, jit in (("the strongest sqpmethod", False), ("JIT-compiled sqpmethod", True)):
        for clock_name, col, ref_v in (("wall", 2, ref_t), ("CPU", 4, ref_c)):
            group = [row for row in rows if row[1].family == "sqpmethod"
                     and row[1].jit == jit and row[6]["failures"] == 0]
            if not group:
                continue
            best = min(group, key=lambda g: g[col])
            v = best[col]
            drms = 100 * (ref_rms / best[6]["formation_rms"] - 1)
            out.append(
                f"* `--collision {form}`, {who}, {clock_name} time, against {kind} ({best[0]}, "
                f"{1e3 * v:.3f} ms): {1e3 * ref_v:.3f} ms = **{ref_v / v:.2f}x** its time: "
                + ("**no slower**" if ref_v <= v else
                   f"**slower by {100 * (ref_v / v - 1):.0f} %**")
                + f"; formation RMS {drms:+.1f} % against it ("
                + ("within" if abs(drms) <= 5 else "outside") + " 5 %)"
                + (f"; {failures} fallbacks" if failures else ""))
    return out


def _ms(v: Optional[float]) -> str:
    return "-" if v is None else f"{1e3 * v:.3f}"


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = study.parser("targets", __doc__)
    ap.add_argument("--duration", type=float, default=None,
                    help="simulated time [s] (default: the scenario's 63 s)")
    ap.add_argument("--formulations", default=",".join(FORMULATIONS),
                    help="comma-separated collision formulations (default: both)")
    args = ap.parse_args(argv)
    study.check_rounds(ap, args)
    from .solvers import check_peers

    peers_note = check_peers(None)
    if peers_note:  # (before any work: the CasADi peers' absence is said, not hidden)
        print(peers_note, file=sys.stderr)
    forms = [f.strip() for f in args.formulations.split(",") if f.strip()]
    bad = [f for f in forms if f not in FORMULATIONS]
    if bad:
        ap.error(f"--formulations: unknown {bad}; choose among {', '.join(FORMULATIONS)}")
    import dmpc

    from .closed_loop import run_closed_loop
    from .solvers import TUNED_TOLERANCES

    duration = 0.5 if args.quick and args.duration is None else args.duration
    rounds = 1 if args.quick else args.rounds
    configs = configurations(args.quick)
    payloads = {}
    for form in forms:
        cfg = dmpc.load_scenario("circle", **{"controller.collision": form})
        if duration is not None:
            cfg = cfg.replace(duration=duration)
        payloads[form] = {"config": cfg.to_dict()}
    plan = [(f"{form}: {lab}", (form, spec)) for form in forms for lab, spec in configs]
    clock = study.Clock()

    def run(item: tuple) -> dict:
        form, spec = item
        return run_closed_loop(spec, payloads[form])

    runs = study.interleaved(plan, rounds, run, lambda r: (
        f"{1e3 * r['t_solve_median']:.3f} ms median, {r['nit_mean']:.2f} it, "
        f"RMS {1e3 * r['formation_rms']:.2f} mm"))
    clock.stop()
    cfg0 = dmpc.config_from_dict(next(iter(payloads.values()))["config"])
    steps = round(cfg0.duration / cfg0.Ts)
    lines = study.header(
        "Real-time target at Np = 10: sqpkit against every peer at its strongest", "targets",
        list(argv or []), clock,
        [f"**Scenario:** `circle` (5 robots, Np = {cfg0.horizon}, {cfg0.duration:.1f} s, "
         f"{steps} steps x 5 robots per run, noise on, seed {cfg0.seed}); {rounds} interleaved "
         "rounds over all configurations and both formulations; times are medians over the "
         "rounds of each run's per robot-step median (p95)",
         "**Stopping rules:** sqpkit `tol=1e-6` (scaled KKT), `constraint_tol=1e-8`, 100 "
         "iterations; SLSQP `ftol=1e-6` (dmpc's); tuned sqpmethod "
         f"{TUNED_TOLERANCES['sqpmethod']}; tuned IPOPT {TUNED_TOLERANCES['ipopt']}; the "
         "previous sqpmethod set-up `tol_pr=tol_du=1e-8`. None loosened for a time.",
         "**Columns:** it. = SQP (IPOPT: interior-point) iterations per robot-step, mean; "
         "f-evals = objective evaluations per robot-step, mean, as each solver counts them "
         "(SLSQP's include its finite differences); rows = collision rows (penalty terms) per "
         "robot-step in the structure solved, mean (dmpc keeps only the rows that can become "
         "active: its mean is the smallest); eval / QP = median per robot-step time in user "
         "functions / the QP solver; wall = the solve call's wall-clock time as dmpc logs it, "
         "CPU = the process CPU time (`time.process_time`) of the same call (both include "
         "the two clock reads around it, a few us, for every configuration)",
         "**sqpkit default = batched** (`solver.batch`, `dmpc/batch.py`; the simulation's "
         "default since it can run there, `solver.batch = false` for one solve per robot, "
         "which a robot process of the distributed mode always does): the 5 robots' local "
         "problems of a step solved as one sqpkit problem (stacked variables, block-diagonal "
         "Jacobian, one Hessian block per robot: BFGS, or each robot's exact Hessian, the QP "
         "solved block by block with DAQP); its per robot-step time is the batch's time "
         "divided by 5, its it. and f-evals are the batch's (every robot's functions are "
         "evaluated that often); every robot's part passes its own KKT test (`tol=1e-6`, "
         "`constraint_tol=1e-8`) or is solved again on its own (counted: 'solved again' in "
         "the fallbacks column)"])
    verdict: list[str] = []
    panels: dict[str, list] = {"wall": [], "cpu": []}
    for form in forms:
        ref = runs[f"{form}: {configs[0][0]}"]
        ref_t = study.median(r["t_solve_median"] for r in ref)
        ref_c = study.median(r["t_cpu_median"] for r in ref)
        ref_rms = ref[0]["formation_rms"]
        kind = "constraints" if form == "constraint" else "a penalty"
        lines += [f"## Collision avoidance as {kind} (`--collision {form}`)", "",
                  "| configuration | wall median [ms] | wall p95 [ms] | x sqpkit | run medians "
                  "[ms] | CPU median [ms] | CPU p95 [ms] | x sqpkit (CPU) | it. | f-evals | rows "
                  "| eval [ms] | QP [ms] | formation RMS [mm] | vs sqpkit | fallbacks |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        rows = []
        for lab, spec in configs:
            rr = runs[f"{form}: {lab}"]
            t = study.median(r["t_solve_median"] for r in rr)
            tp = study.median(r["t_solve_p95"] for r in rr)
            c = study.median(r["t_cpu_median"] for r in rr)
            cp = study.median(r["t_cpu_p95"] for r in rr)
            r0 = rr[0]
            solver_rows = r0.get("solver_rows_mean")
            n_rows = solver_rows if solver_rows is not None else r0["rows_mean"]
            te = study.median(r["t_eval_median"] for r in rr) if r0.get("t_eval_median") \
                is not None else None
            tq = study.median(r["t_qp_median"] for r in rr) if r0.get("t_qp_median") \
                is not None else None
            rows.append((lab, spec, t, tp, c, cp, r0))
            lines.append(
                f"| {lab} (`{spec.name}`) | {1e3 * t:.3f} | {1e3 * tp:.3f} | {t / ref_t:.2f} | "
                + ", ".join(f"{1e3 * r['t_solve_median']:.3f}" for r in rr)
                + f" | {1e3 * c:.3f} | {1e3 * cp:.3f} | {c / ref_c:.2f} "
                f"| {r0['nit_mean']:.2f} | {r0['nfev_mean']:.2f} | {n_rows:.1f} | "
                f"{_ms(te)} | {_ms(tq)} | {1e3 * r0['formation_rms']:.2f} | "
                f"{100 * (r0['formation_rms'] / ref_rms - 1):+.1f} % | {r0['failures']}"
                + (f" ({r0['batch_solved_again']} solved again)"
                   if r0.get("batch_solved_again") is not None else "") + " |")
        lines.append("")
        panels["wall"].append((f"--collision {form}: wall time", [
            (lab, 1e3 * t, 1e3 * tp) for lab, _, t, tp, _, _, _ in rows]))
        panels["cpu"].append((f"--collision {form}: CPU time", [
            (lab, 1e3 * c, 1e3 * cp) for lab, _, _, _, c, cp, _ in rows]))
        whos = [("sqpkit default (batched)", rows[0])] + [
            (b[0], b) for b in rows[1:] if b[1].family == "sqpkit" and b[1].batch] + [
            ("sqpkit per robot (solver.batch = false)", b) for b in rows
            if b[1].name == BASE[0][1]]
        for who, (_, _, who_t, _, who_c, _, who_r0) in whos:
            who_rms = who_r0["formation_rms"]
            verdict += _verdict(form, who, rows, who_t, who_c, who_rms, who_r0["failures"])
    figs = {k: study.bar_figure(args.out.parent / "figures" / f"{args.out.stem}"
                                f"{'' if k == 'wall' else '_cpu'}.png", v,
                                f"per robot-step solve {k} time [ms] (bar: median, line: p95)",
                                reference=configs[0][0])
            for k, v in panels.items()}
    lines += ["## The target", "",
              "sqpkit's default per robot-step median against the strongest sqpmethod "
              "configuration of each formulation (the lowest median among the non-JIT ones "
              "without fallbacks) and against the faster JIT-compiled sqpmethod, by wall time "
              "(what a controller waits for) and by the process's CPU time during the solve "
              "(what the solver computed: on this shared, oversubscribed machine a process loses "
              "the CPU to others in the middle of a solve, which wall time counts):", ""] + verdict
    lines += ["", f"![per robot-step solve wall time](figures/{figs['wall'].name})", "",
              f"![per robot-step solve CPU time](figures/{figs['cpu'].name})"]
    study.write(args.out, lines, {k: v for k, v in runs.items()})
    return 0
