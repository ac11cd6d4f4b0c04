"""The bond cycle (thesis section 3.1.1, Tables 7.6, 7.7): design every move of a closed cycle and its cycle time.

:func:`solve_cycle` designs the moves between consecutive waypoints (each move starts where
the last ended, so a closed cycle returns to its first waypoint), evaluates each on the
evaluation plant with :func:`wb_ocp.analysis.evaluate`, and adds up

    cycle_time_s = sum(move times) + sum(settling times) + dwell,

where a move's settling time is how long after its end the tip acceleration takes to stay
below the move's vibration limit (10 m/s^2) on the evaluation plant.

Amplifier lag. A command designed without the amplifier lag ``1/(tau s + 1)`` rings on a plant
that has it (the acting torque switches ``tau = 0.45 ms`` late; measured: 170-250 m/s^2 residual
and 1.3-1.5 ms settling per move on the thesis machine, see ``benchmarks/results/cycle.md``).
When the evaluation plant has the lag, put it in the design plant too
(``NonlinearWireBonder(amplifier_lag=True)``, ``[plant] amplifier_lag = true``): the OCP then
designs the command through the ``torque_acting`` state and the cycle meets the limit.

Commands designed on a model without gravity (the linear model) are evaluated on a plant with
gravity (the nonlinear one) with the evaluation plant's gravity torque added along the planned
crank angle (:func:`gravity_compensated`), as a drive's gravity offset would; otherwise the
crank would sag after the move and the evaluation would measure the sag, not the command.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .analysis.memo import evaluate_memo
from .analysis.simulate import Trajectory, simulate
from .analysis.vibration import VibrationReport
from .command import Command
from .errors import ProblemError, SolveError
from .ocp.context import default_transcription
from .ocp.problem import Cycle, Move, Problem, SolverOptions, validate_scenarios
from .ocp.transcription import MultipleShooting
from .parallel import auto_threads, auto_workers, process_pool, thread_pool, threads_supported, worth_a_pool
from .plants.base import Plant
from .robustness import box_summary
from .solution import Solution
from .threads import blas_threads
from .validation import integer

log = logging.getLogger(__name__)

#: Rough design time of one move for ``workers="auto"`` (benchmarks/results/cycle_speed.md: 3-15 s per move of
#: the robust nonlinear bond cycle; milliseconds on LTI plants).
MOVE_SECONDS_NONLINEAR = 5.0
MOVE_SECONDS_LTI = 0.05
#: Sub-pieces per command piece for the gravity feedforward staircase (error < hold / 40).
GRAVITY_SUBPIECES = 20


@dataclass
class CycleMove:
    """One designed move of a cycle and its evaluation.

    Attributes
    ----------
    index : 1-based position in the cycle
    solution : the designed :class:`~wb_ocp.solution.Solution`
    report : evaluation on the cycle's evaluation plant
    design_plant : the nominal plant it was designed on (robust copies excluded)
    """

    index: int
    solution: Solution
    report: VibrationReport
    design_plant: Plant

    @property
    def name(self) -> str:
        return self.solution.move.name or f"move{self.index}"

    @property
    def file_name(self) -> str:
        """Solution file name: move index first, so a directory listing is in cycle order."""
        return f"{self.index}_{self.name}.json"

    @property
    def move_time_s(self) -> float:
        return self.solution.move_time_s

    @property
    def settling_time_s(self) -> float:
        return self.report.settling_time_s

    def to_dict(self) -> dict[str, Any]:
        """The README's ``--json`` keys of the move plus its evaluation (``settling_time_s`` included)."""
        rep = self.report
        return {
            **self.solution.summary(),
            "index": self.index,
            "start": self.solution.move.start,
            "end": self.solution.move.end,
            "residual_vibration_m_s2": rep.residual_vibration_m_s2,
            "percentage_residual": rep.percentage_residual,
            "settling_time_s": rep.settling_time_s,
            "end_position_error": rep.end_position_error,
            "vibration_limit_m_s2": rep.vibration_limit_m_s2,
            "within_limit": rep.within_limit,
            "evaluation_plant": rep.plant,
            **({"box": box_summary(self.solution)} if "box" in self.solution.checks else {}),
        }


@dataclass
class CycleResult:
    """A designed bond cycle.

    Attributes
    ----------
    cycle : the :class:`~wb_ocp.ocp.problem.Cycle`
    moves : one :class:`CycleMove` per move, in cycle order
    evaluation_plant : the plant every move was judged on
    front_end, robust, scenarios : how the moves were designed
    solve_time_s : wall time of the whole design
    """

    cycle: Cycle
    moves: list[CycleMove]
    evaluation_plant: Plant
    front_end: str
    robust: int
    scenarios: tuple[dict[str, float], ...] = ()
    solve_time_s: float = 0.0
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def move_time_total_s(self) -> float:
        return float(sum(m.move_time_s for m in self.moves))

    @property
    def settling_time_total_s(self) -> float:
        return float(sum(m.settling_time_s for m in self.moves))

    @property
    def dwell_s(self) -> float:
        return self.cycle.dwell_total_s

    @property
    def cycle_time_s(self) -> float:
        """Sum of move times + sum of settling times + dwell (thesis Table 7.7); inf if a move never settles."""
        return self.move_time_total_s + self.settling_time_total_s + self.dwell_s

    @property
    def worst_residual_m_s2(self) -> float:
        return max(m.report.residual_vibration_m_s2 for m in self.moves)

    @property
    def within_limit(self) -> bool:
        return all(m.report.within_limit for m in self.moves)

    @property
    def solutions(self) -> list[Solution]:
        return [m.solution for m in self.moves]

    def timeline(self) -> list[tuple[str, str, float, float]]:
        """Segments ``(name, kind, start_s, duration_s)``, kind ``"move"`` | ``"settle"`` | ``"dwell"``.

        The thesis gives the dwell only as a per-cycle total, so it is one block at the end.
        """
        out, t = [], 0.0
        for m in self.moves:
            out.append((f"{m.index} {m.name}", "move", t, m.move_time_s))
            t += m.move_time_s
            if not math.isfinite(m.settling_time_s):
                out[-1] = (f"{m.index} {m.name} (never settles)", "move", out[-1][2], out[-1][3])
            elif m.settling_time_s > 0:
                out.append((f"{m.index} settling", "settle", t, m.settling_time_s))
                t += m.settling_time_s
        out.append(("dwell", "dwell", t, self.dwell_s))
        return out

    def trajectories(self, plant: Plant | None = None) -> list[tuple[str, Command, Trajectory]]:
        """``(label, command, trajectory)`` of every move on ``plant`` (default: the evaluation plant)."""
        ev = plant or self.evaluation_plant
        out = []
        for m in self.moves:
            cmd = gravity_compensated(m.solution, m.design_plant, ev)
            _, traj = evaluate_move(m.solution, m.design_plant, ev)
            out.append((f"{m.index} {m.name}", cmd, traj))
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "status": "optimal" if all(m.solution.status == "optimal" for m in self.moves) else "partial",
            "moves": [m.to_dict() for m in self.moves],
            "move_time_total_s": self.move_time_total_s,
            "settling_time_total_s": self.settling_time_total_s,
            "dwell_total_s": self.dwell_s,
            "cycle_time_s": self.cycle_time_s,
            "worst_residual_m_s2": self.worst_residual_m_s2,
            "within_limit": self.within_limit,
            "closed": self.cycle.closed,
            "front_end": self.front_end,
            "robust_order": self.robust,
            "scenarios": [dict(s) for s in self.scenarios],
            **({"robustness": self.meta["robustness"]} if "robustness" in self.meta else {}),
            "design_plant": self.moves[0].design_plant.name if self.moves else "",
            "evaluation_plant": self.evaluation_plant.name,
            "solve_time_s": self.solve_time_s,
        }

    def save(self, directory: str | Path) -> list[Path]:
        """Write each move's solution file into ``directory`` (``1_<name>.json``, ...); returns the paths."""
        from .io import save_solution

        d = Path(directory)
        return [save_solution(m.solution, d / m.file_name) for m in self.moves]


# ---------------------------------------------------------------------------------------
# evaluation


def gravity_compensated(sol: Solution, design_plant: Plant, plant: Plant) -> Command:
    """``sol``'s command with ``plant``'s hold torque added where the design plant has none.

    The added torque is ``plant.hold_input(theta_plan(t)) - design_plant.hold_input(...)`` along the
    design model's planned position, as a staircase of :data:`GRAVITY_SUBPIECES` pieces per command
    piece (zero-order hold; one per sample for a design at the drive rate). Returns the command
    unchanged if both plants hold alike.
    """
    cmd = sol.command
    move = sol.move
    if all(abs(plant.hold_input(p) - design_plant.hold_input(p)) < 1e-12 for p in (move.start, move.end)):
        return cmd
    plan = simulate(cmd, design_plant, after_s=0.0, start=move.start)
    k = cmd.knots_s
    # a design at the drive rate: the drive changes the torque once per sample, gravity included
    pieces = 1 if sol.move.drive_rate_hz is not None else GRAVITY_SUBPIECES
    sub = np.unique(np.concatenate([np.linspace(a, b, pieces + 1) for a, b in zip(k[:-1], k[1:])]))
    mid = 0.5 * (sub[:-1] + sub[1:])
    theta = np.interp(mid, plan.t, plan.position)
    extra = np.array([plant.hold_input(th) - design_plant.hold_input(th) for th in theta])
    if cmd.hold == "zoh":
        base = cmd.torque(mid)
    else:  # a first-order hold becomes a fine staircase of its midpoint values
        base = np.interp(mid, k, cmd.values)
    return Command(sub, base + extra, "zoh",
                   hold_after=cmd.hold_after + plant.hold_input(move.end) - design_plant.hold_input(move.end),
                   hold_before=cmd.hold_before + plant.hold_input(move.start) - design_plant.hold_input(move.start),
                   label=cmd.label)


def evaluate_move(sol: Solution, design_plant: Plant, plant: Plant,
                  after_s: float | None = None) -> tuple[VibrationReport, Trajectory]:
    """Evaluate one designed move on ``plant`` (gravity-compensated if designed without gravity)."""
    cmd = gravity_compensated(sol, design_plant, plant)
    # memoised: a move designed at a drive rate was just simulated on the same plant by the design's check
    return evaluate_memo(cmd, plant, target=sol.move.end, limit=sol.move.vibration_limit, start=sol.move.start,
                         after_s=after_s)


def evaluate_cycle(result: CycleResult, plant: Plant) -> list[VibrationReport]:
    """Re-evaluate every move of ``result`` on another plant (e.g. a scaled one for robustness)."""
    return [evaluate_move(m.solution, m.design_plant, plant)[0] for m in result.moves]


def cycle_time_on(result: CycleResult, reports: Sequence[VibrationReport]) -> float:
    """Cycle time of ``result``'s moves with the settling times of ``reports``."""
    return result.move_time_total_s + float(sum(r.settling_time_s for r in reports)) + result.dwell_s


# ---------------------------------------------------------------------------------------
# design


def _warm_starts(warm_start: Any, n: int) -> list[Any]:
    """One warm start per move from a directory (files ``<index>_*.json``), a list, or one solution/file."""
    from .design import load_warm_start
    from .io import load_solution

    if isinstance(warm_start, (list, tuple)):
        if len(warm_start) != n:
            raise ProblemError(f"warm_start: expected {n} solutions (one per move), got {len(warm_start)}")
        return [load_warm_start(w) for w in warm_start]
    if isinstance(warm_start, (str, Path)) and Path(warm_start).is_dir():
        d = Path(warm_start)
        out = []
        for i in range(1, n + 1):
            files = sorted(d.glob(f"{i}_*.json"))
            out.append(load_solution(files[0]) if files else None)
        if not any(out):
            raise ProblemError(f"warm_start: no solution files named '<index>_<name>.json' in {d}")
        return out
    return [load_warm_start(warm_start)] * n


def _plants_for(plant: Plant | Sequence[Plant], n: int) -> list[Plant]:
    if isinstance(plant, Plant):
        return [plant] * n
    plants = list(plant)
    if len(plants) != n or not all(isinstance(p, Plant) for p in plants):
        raise ProblemError(f"plant: expected a Plant or {n} plants (one per move)")
    return plants


def solve_cycle(
    problem_or_plant: Problem | Plant | Sequence[Plant],
    cycle: Cycle | None = None,
    *,
    front_end: Any = None,
    robust: int | None = None,
    scenarios: Any = None,
    robustness: Any = None,
    evaluation_plant: Plant | None = None,
    transcription: MultipleShooting | None = None,
    solver: SolverOptions | None = None,
    warm_start: Any = None,
    plants: Sequence[Plant] | None = None,
    workers: int | str = 1,
    threads: int | str = "auto",
    progress: Callable[[int, int, CycleMove], None] | None = None,
    **front_end_options: Any,
) -> CycleResult:
    """Design every move of a bond cycle and evaluate the cycle time.

    Parameters
    ----------
    problem_or_plant : a :class:`Problem` with a ``cycle`` (its plant, front end, robustness,
        transcription, solver and evaluation plant are the defaults), a design plant, or one
        design plant per move (e.g. the linear model with Table 7.3 inertias)
    cycle : the :class:`Cycle` (default: the problem's)
    front_end : front-end name or instance (default: the problem's, else ``"bang-bang"``)
    robust : robust order (thesis eq. 6.26); scenarios : scale dicts sharing each command
    robustness : a :class:`~wb_ocp.ocp.box.Box`: every move robust over the whole box (default: the
        problem's; :func:`wb_ocp.robustness.solve_box`)
    evaluation_plant : plant the moves are judged on (default: the problem's, else the design plant)
    warm_start : a directory of solution files ``<index>_<name>.json``, a list with one solution
        (or path, or None) per move, or one solution for every move
    plants : one design plant per move, overriding the problem's plant (see :func:`cycle_plants`)
    workers : design the moves in this many processes (moves are independent; 1 = in this process);
        ``"auto"``: :func:`wb_ocp.parallel.auto_workers` (a pool only on idle cores, for non-LTI moves)
    threads : with one process (``workers`` 1), design the moves in this many threads of it (CasADi releases
        the GIL while it evaluates: two moves at once on two cores, no start-up; :mod:`wb_ocp.parallel`);
        ``"auto"``: one per core this process may use (:func:`wb_ocp.parallel.auto_threads`) for bang-bang moves on
        one plant without a box, else 1 (IPOPT, which the others mostly run, runs one at a time: use ``workers``);
        1 = one move after the other.
        The designs do not depend on it (the same numbers, bit for bit)
    progress : called as ``progress(k, n, cycle_move)`` after each move (``k`` moves done)
    **front_end_options : passed to the front end (default: the problem's, if the front end is its own)

    Returns
    -------
    CycleResult
    """
    wall = time.perf_counter()
    if isinstance(problem_or_plant, Problem):
        prob = problem_or_plant
        cycle = cycle or prob.cycle
        plant: Any = prob.plant
        if front_end is None:
            front_end = prob.front_end
            front_end_options = front_end_options or dict(prob.front_end_options)
        robust = prob.robust if robust is None else robust
        scenarios = list(prob.scenarios) if scenarios is None else scenarios
        robustness = prob.robustness if robustness is None else robustness
        evaluation_plant = evaluation_plant or prob.evaluation_plant
        transcription = transcription or prob.transcription
        solver = solver or prob.solver
    else:
        plant = problem_or_plant
    if not isinstance(cycle, Cycle):
        raise ProblemError("cycle: expected a Cycle (a problem file with a [cycle] table)")
    front_end = front_end or "bang-bang"
    robust = robust or 0
    n = len(cycle.moves)
    plants = _plants_for(plant if plants is None else plants, n)
    warm = _warm_starts(warm_start, n)
    fe_name = front_end if isinstance(front_end, str) else getattr(front_end, "name", str(front_end))
    for i in range(1, n):
        if abs(cycle.moves[i - 1].end - cycle.moves[i].start) > 1e-12:
            raise ProblemError(f"cycle: move {i + 1} ({cycle.moves[i].name}) does not start where move {i} ended")
    jobs = []
    for i, (move, pl, ws) in enumerate(zip(cycle.moves, plants, warm), start=1):
        pl.check_position(move.start, f"cycle.waypoints[{i - 1}]")
        if ws is not None and not _same_direction(ws, move):
            ws = None
        jobs.append(dict(index=i, move=move, plant=pl, warm_start=ws, front_end=front_end, robust=robust,
                         scenarios=list(scenarios or []) or None, robustness=robustness,
                         transcription=default_transcription(pl, transcription),
                         solver=solver, evaluation_plant=evaluation_plant or pl, options=dict(front_end_options)))
    moves: list[CycleMove] = []

    def done(cm: CycleMove) -> None:
        moves.append(cm)
        log.info("move %d/%d %s: %.4f ms, residual %.3g m/s^2, settling %.4f ms", cm.index, n, cm.name,
                 cm.move_time_s * 1e3, cm.report.residual_vibration_m_s2, cm.settling_time_s * 1e3)
        if progress is not None:
            progress(len(moves), n, cm)

    if workers == "auto":  # a pool only on idle cores, and only for moves that take seconds (non-LTI)
        workers = auto_workers(n, MOVE_SECONDS_NONLINEAR if not all(p.is_lti for p in plants) else MOVE_SECONDS_LTI)
    workers = integer("workers", workers, 1, 64)
    if threads == "auto":
        threads = _auto_threads(jobs, fe_name, robustness is not None or bool(scenarios))
    threads = integer("threads", threads, 1, 64)
    if threads > 1 and not threads_supported():
        log.warning("threads=%d: this CasADi build has no thread-safe symbolics; the moves run in one thread", threads)
        threads = 1
    pooled = worth_a_pool(n, workers)
    if pooled:
        _design_parallel(jobs, min(workers, n), done)
    else:
        _design_threaded(jobs, min(threads, n), done)
    moves.sort(key=lambda m: m.index)
    result = CycleResult(cycle, moves, evaluation_plant or plants[0], fe_name, robust,
                         validate_scenarios(scenarios), time.perf_counter() - wall)
    result.meta["workers"], result.meta["threads"] = (min(workers, n), 1) if pooled else (1, min(threads, n))
    if robustness is not None:
        result.meta["robustness"] = robustness.to_dict()
    return result


def _auto_threads(jobs: list[dict[str, Any]], fe_name: str, box_or_scenarios: bool) -> int:
    """``threads="auto"`` of :func:`solve_cycle`. Threads pay where CasADi's evaluations dominate (bang-bang on one
    plant: the arc Newton, the drive-rate LPs, the LTI path): one per core (:func:`wb_ocp.parallel.auto_threads`).
    IPOPT and HiGHS run one at a time (:func:`wb_ocp.parallel.native_solver`), and a box's scenario exchanges or
    several scenarios (``box_or_scenarios``: the min-peak LPs of every scenario, the worst-case search, Python between
    them) or another front end (mostly IPOPT) gain nothing from a second thread (the box cycle, compiled blocks:
    40-48 s in one thread, 43-44 s in two, 32 s in two processes, ``workers=2``): one thread. So does a re-run,
    every move warm-started from a design of the same move:
    each is then one warm IPOPT re-solve and the scipy check, which holds the GIL (the robust bond cycle from its
    own files: 0.08 s in one thread, 0.10 s in two)."""
    rerun = all(j["warm_start"] is not None and j["warm_start"].move == j["move"] for j in jobs)
    return auto_threads(len(jobs)) if fe_name == "bang-bang" and not box_or_scenarios and not rerun else 1


def _design_move(job: dict[str, Any]) -> CycleMove:
    """Design and evaluate one move of a cycle (``job`` as built by :func:`solve_cycle`)."""
    from .design import solve

    pl = job["plant"]
    try:
        sol = solve(pl, job["move"], job["front_end"], robust=job["robust"], scenarios=job["scenarios"],
                    transcription=job["transcription"], solver=job["solver"], warm_start=job["warm_start"],
                    robustness=job.get("robustness"), **job["options"])
    except SolveError as exc:  # name the move: a cycle has five
        raise SolveError(f"move {job['index']} ({job['move'].name}): {exc}", exc.status) from None
    rep, _ = evaluate_move(sol, pl, job["evaluation_plant"])
    return CycleMove(job["index"], sol, rep, pl)


def _design_threaded(jobs: list[dict[str, Any]], threads: int, done: Callable[[CycleMove], None]) -> None:
    """Design the moves in ``threads`` threads of this process (one: in order), calling ``done`` in this thread
    as each finishes. The longest moves go first (they take longest: the descent to first bond is ~40 % of the
    robust bond cycle), so that the short ones fill the other thread."""
    if threads <= 1:
        for job in jobs:
            done(_design_move(job))
        return
    from concurrent.futures import as_completed

    order = sorted(jobs, key=lambda j: -abs(j["move"].end - j["move"].start))
    with blas_threads(), thread_pool(threads) as pool:
        futures = [pool.submit(_design_move, job) for job in order]
        try:
            for fut in as_completed(futures):
                done(fut.result())
        finally:  # a failed move (or an interrupt): start no further ones
            for fut in futures:
                fut.cancel()


def _design_remote(job: dict[str, Any]) -> tuple[int, dict[str, Any], dict[str, Any]]:
    """Worker side of :func:`_design_parallel`: plants travel as specs, solutions as file dicts."""
    from .io import solution_from_dict
    from .plants import from_spec

    job = dict(job)
    job["plant"] = from_spec(job["plant"])
    job["evaluation_plant"] = from_spec(job["evaluation_plant"])
    if job["warm_start"] is not None:
        job["warm_start"] = solution_from_dict(job["warm_start"])
    cm = _design_move(job)
    from .io import solution_to_dict

    return cm.index, solution_to_dict(cm.solution), dataclasses.asdict(cm.report)


def _design_parallel(jobs: list[dict[str, Any]], workers: int, done: Callable[[CycleMove], None]) -> None:
    """Design the moves in ``workers`` processes (:mod:`wb_ocp.parallel`), calling ``done`` as each finishes."""
    from concurrent.futures import as_completed

    from .io import solution_from_dict, solution_to_dict

    plants = {job["index"]: job["plant"] for job in jobs}
    remote = []
    for job in jobs:
        r = dict(job, plant=job["plant"].spec(), evaluation_plant=job["evaluation_plant"].spec())
        if r["warm_start"] is not None:
            r["warm_start"] = solution_to_dict(r["warm_start"])
        remote.append(r)
    with process_pool(workers) as pool:
        futures = [pool.submit(_design_remote, r) for r in remote]
        for fut in as_completed(futures):
            i, sol_d, rep_d = fut.result()
            done(CycleMove(i, solution_from_dict(sol_d), VibrationReport(**rep_d), plants[i]))


def _same_direction(ws: Solution, move: Move) -> bool:
    """A warm start helps only if it moved the same way (its arc structure then fits)."""
    return math.copysign(1.0, ws.move.end - ws.move.start) == move.direction


def cycle_plants(plant: Plant, cycle: Cycle, kind: str | None = None) -> list[Plant]:
    """One design plant per move: ``plant`` converted to ``kind`` (``"linear"`` | ``"nonlinear"``).

    Converting to the linear model gives each move its move-averaged inertia
    (:func:`wb_ocp.plants.convert`); ``kind=None`` keeps ``plant`` for every move.
    """
    from .plants import convert

    if kind is None:
        return [plant] * len(cycle.moves)
    return [convert(plant, kind, m.start, m.end) for m in cycle.moves]


__all__ = ["CycleMove", "CycleResult", "solve_cycle", "evaluate_move", "evaluate_cycle", "cycle_time_on",
           "gravity_compensated", "cycle_plants"]
