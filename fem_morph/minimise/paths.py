"""Following a family of minimisations: a load parameter t dialled from 0 to its end with
warm starts, adaptive steps, cut back on failure, the last good state kept (the activation
path of the forward shell, thickness paths, relaxations)."""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .newton import minimise
from .problem import EnergyProblem, MinimiseOptions, MinimiseResult


@dataclass
class PathStep:
    t: float
    result: MinimiseResult
    state: np.ndarray | None  # local array of w (owned + ghosts), if kept


@dataclass
class PathResult:
    converged: bool
    reason: str
    t_reached: float
    steps: list  # accepted PathStep
    n_failed: int
    time: float

    @property
    def iterations(self) -> int:
        return sum(s.result.iterations for s in self.steps)


def follow_path(problem: EnergyProblem, set_param: Callable[[float], None], t_end: float = 1.0,
                t_start: float = 0.0, step: float = 0.1, step_min: float = 1e-4,
                step_max: float = 0.5, easy_iterations: int = 6, keep_states: bool = False,
                options: MinimiseOptions | None = None, on_step: Callable = None,
                t_values=None, inner_options: MinimiseOptions | None = None,
                settle: Callable | None = None) -> PathResult:
    """Continuation in a parameter t from ``t_start`` to ``t_end``: at each step set t (through
    ``set_param``, which updates Constants/Functions), minimise from the previous solution (warm
    start), and accept; a failed step is undone (state restored) and retried with half the step;
    a step that converges in ≤ ``easy_iterations`` grows the next one by 1.5×. Below ``step_min``
    the path stops, marked not converged, with the last good state kept in ``problem.w``.

    ``t_values``: a fixed sequence instead (e.g. family members); a failure there is retried
    through intermediate values between the last good t and the failed one.

    ``inner_options``: the Newton options of the steps before the end (a looser tolerance:
    those states only start the next step); the end's step uses ``options``.

    ``settle``: called as ``settle(t, res)`` after a converged step, before it is accepted; it
    may move the state (a path that keeps its states leaves the saddles it reaches there) and
    returns the :class:`MinimiseResult` that stands for the step (``res`` when it did not move;
    one not converged fails the step).
    """
    t0 = time.perf_counter()
    opt = options or MinimiseOptions()
    steps: list[PathStep] = []
    n_failed = 0
    t = t_start
    good = problem.state_vector()
    targets = list(t_values) if t_values is not None else None
    direction = 1.0 if t_end >= t_start else -1.0
    while True:
        if targets is not None:
            if not targets:
                break
            t_next = targets[0]
        else:
            if direction * (t_end - t) <= 1e-14:
                break
            t_next = t + direction * min(step, abs(t_end - t))
        set_param(t_next)
        end = (abs(t_next - t_end) <= 1e-14 if targets is None
               else len(targets) == 1 and abs(t_next - targets[0]) < 1e-15)
        res = minimise(problem, opt if end or inner_options is None else inner_options)
        if res.converged and settle is not None:
            res = settle(t_next, res)
        if res.converged:
            good = problem.state_vector()
            state = problem.w.x.array.copy() if keep_states else None
            steps.append(PathStep(t_next, res, state))
            if on_step is not None:
                on_step(t_next, res)
            if targets is not None and abs(t_next - targets[0]) < 1e-15:
                targets.pop(0)
            if targets is None and res.iterations <= easy_iterations:
                step = min(step * 1.5, step_max)
            t = t_next
            if targets is not None:
                step = abs(targets[0] - t) if targets else step
            continue
        n_failed += 1
        problem.set_state(good)
        set_param(t)
        half = abs(t_next - t) / 2
        if half < step_min:
            return PathResult(False, f"step at t = {t:.6g} failed ({res.reason}) even at "
                              f"step = {2 * half:.3g} < step_min; last good state kept", t,
                              steps, n_failed, time.perf_counter() - t0)
        if targets is not None:
            targets.insert(0, t + direction * half if targets[0] != t else targets[0])
        else:
            step = half
    return PathResult(True, "reached the end of the path", t, steps, n_failed,
                      time.perf_counter() - t0)
