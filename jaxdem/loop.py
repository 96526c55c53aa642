"""The chunked host loop: every run of jaxdem (single, batched, coupled DEM-FEM, forward-mode)
steps through `run_chunks`.

A chunk of steps runs inside one jitted call; afterwards the host reads the status bits. A chunk
that overflowed a neighbour capacity is re-run from its start after the capacities have grown
(no contact is ever dropped); a non-finite state stops the run with `SimulationError` after the
chunk's output has been written. Progress goes to stderr: one updating line on a terminal, one
line per update in a file or pipe.
"""

from __future__ import annotations

import dataclasses
import sys
import time as _time
from typing import Any, Callable

import jax.numpy as jnp
import numpy as np

from .state import Status

__all__ = ["SimulationError", "NeighbourOverflow", "Stepper", "Progress", "run_chunks", "status_bits",
           "retry_on_overflow"]


class SimulationError(RuntimeError):
    """A run stopped because its state became invalid (status bits say why)."""


class NeighbourOverflow(RuntimeError):
    """A run whose capacities cannot grow in place overflowed (the caller grows and restarts it)."""


def status_bits(carry) -> int:
    """OR of the status bits of `carry` (a state, a batch of states, or anything with `.status`)."""
    return int(np.bitwise_or.reduce(np.asarray(carry.status).reshape(-1)))


def _refuse_growth(carry, config):
    raise NeighbourOverflow("neighbour capacity overflowed in a run that cannot grow in place")


@dataclasses.dataclass(frozen=True)
class Stepper:
    """How `run_chunks` advances one kind of run.

    Attributes:
      advance: (carry, config, k) -> carry after k steps (k a traced int32; jitted inside).
      grow: (carry, config) -> (carry, config) with larger neighbour capacities, history carried;
        the default raises `NeighbourOverflow` (the caller restarts the run, e.g. a batch whose
        members must share one capacity from their start).
      n_particles: Grains stepped per step (all members of a batch) [-], for particle-steps/s.
      status: carry -> status bits (default `status_bits`).
    """

    advance: Callable[[Any, Any, Any], Any]
    n_particles: int
    grow: Callable[[Any, Any], tuple] = _refuse_growth
    status: Callable[[Any], int] = status_bits


class Progress:
    """Progress of a long run on stderr: steps, simulated time, particle-steps/s and ETA.

    On a terminal the line updates in place; written to a file or pipe, every update is one line.
    """

    def __init__(self, total: int, n: int, enabled: bool, label: str, stream=None):
        self.total, self.n, self.enabled, self.label = total, n, enabled, label
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = _time.perf_counter()

    def __call__(self, done: int, sim_time: float, extra: str = "") -> None:
        if not self.enabled:
            return
        el = _time.perf_counter() - self.t0
        rate = done * self.n / el if el > 0 else 0.0
        eta = f"{(self.total - done) * el / done:.0f} s" if done else "after the first chunk"
        line = (f"[{self.label}] step {done}/{self.total}  t = {sim_time * 1e3:.3f} ms  "
                f"{rate:.3g} particle-steps/s  ETA {eta} {extra}")
        if self.tty:
            self.stream.write("\r" + line + "   " + ("\n" if done >= self.total else ""))
        else:
            self.stream.write(line.rstrip() + "\n")
        self.stream.flush()


def run_chunks(carry, config, n_steps: int, chunk: int, stepper: Stepper, *, on_chunk=None,
               progress: bool = True, label: str = "jaxdem", stop_when=None, max_regrows: int = 8):
    """Advance `carry` by `n_steps` steps in chunks of `chunk` on the host.

    Args:
      carry: The run's state (a `State`, a batch of states, a `CoupledState`, ...).
      config: Static config (its capacities may grow). n_steps: steps [-]; chunk: steps per call.
      stepper: `Stepper` of this kind of run.
      on_chunk: called with the carry after each accepted chunk (output, checkpoints).
      progress: report on stderr (`Progress`). label: its prefix.
      stop_when: predicate on the carry after a chunk that ends the run early.

    Returns:
      (carry, config, info) with wall_time_s, compute_time_s, steps, regrows, neighbour_rebuilds
      and wall_entry_rebuilds (None for a carry without a list), particle_steps_per_s, status
      (described bits) and lost_particles.
    """
    if n_steps < 0 or chunk < 1:
        raise ValueError(f"'n_steps' = {n_steps} must be >= 0 and 'chunk' = {chunk} >= 1")
    prog = Progress(n_steps, stepper.n_particles, progress, label)
    sim_time = lambda c: float(np.max(np.asarray(c.time)))
    # A first line before the first chunk (compilation and a chunk can take minutes at full scale).
    if n_steps > 0:
        prog(0, sim_time(carry))
    done = regrows = 0
    total_rebuilds = total_wall = 0 if _rebuilds(carry) is not None else None
    t_start = _time.perf_counter()
    t_compute = 0.0
    while done < n_steps:
        k = min(chunk, n_steps - done)
        before = _rebuilds(carry)  # a regrowth re-allocates the list and restarts its count
        t0 = _time.perf_counter()
        new = stepper.advance(carry, config, jnp.asarray(k, jnp.int32))
        bits = stepper.status(new)
        t_compute += _time.perf_counter() - t0
        if bits & Status.NEIGHBOR_OVERFLOW:
            regrows += 1
            if regrows > max_regrows:
                raise SimulationError(f"neighbour list keeps overflowing after {max_regrows} regrowths")
            carry, config = stepper.grow(carry, config)
            continue
        carry = new
        done += k
        if on_chunk is not None:
            on_chunk(carry)
        if bits & Status.NONFINITE:
            raise SimulationError(f"state became non-finite near step {int(np.max(np.asarray(carry.step)))} "
                                  f"(t = {sim_time(carry):.4g} s): {Status.describe(bits)}")
        lost = _lost(carry)
        # Rebuilds per chunk and regrowths say why a run slows down (fast grains or walls, a list
        # outgrowing its capacity).
        extra = []
        if before is not None:
            after = _rebuilds(carry)
            d, dw = after[0] - before[0], after[1] - before[1]
            total_rebuilds += d
            total_wall += dw
            extra.append(f"{d} rebuilds" + (f" ({dw} of the wall entries)" if dw != d else ""))
        extra += [f"regrown {regrows}x"] if regrows else []
        extra += [f"lost {lost}"] if lost else []
        prog(done, sim_time(carry), "  ".join(extra))
        if stop_when is not None and stop_when(carry):
            prog.total = done
            prog(done, sim_time(carry))
            break
    wall = _time.perf_counter() - t_start
    bits = stepper.status(carry)
    info = {"wall_time_s": wall, "compute_time_s": t_compute, "steps": done, "regrows": regrows,
            "neighbour_rebuilds": total_rebuilds, "wall_entry_rebuilds": total_wall,
            "particle_steps_per_s": done * stepper.n_particles / wall if wall > 0 else float("nan"),
            "status": Status.describe(bits), "lost_particles": _lost(carry)}
    return carry, config, info


def _rebuilds(carry):
    """(Pair, wall-entry) rebuilds so far (the most of a batch's members), or None for a carry
    without a list of its own."""
    pairs = getattr(carry, "pairs", None)
    if pairs is None and getattr(carry, "dem", None) is not None:
        pairs = carry.dem.pairs
    if pairs is None:
        return None
    return int(np.max(np.asarray(pairs.rebuilds))), int(np.max(np.asarray(pairs.wall_rebuilds)))


def _lost(carry) -> int:
    if carry.active is None:  # a carry without grains of its own (a forward-mode rollout)
        return 0
    a = np.asarray(carry.active)
    return int(a.size - int(a.sum()))


def retry_on_overflow(run: Callable[[], Any], grow: Callable[[], None], max_tries: int = 8):
    """`run()`; after a `NeighbourOverflow`, `grow()` and run again from the start."""
    for _ in range(max_tries):
        try:
            return run()
        except NeighbourOverflow:
            grow()
    raise SimulationError(f"neighbour list keeps overflowing after {max_tries} regrowths")
