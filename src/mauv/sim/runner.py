"""Multi-rate runner: a :class:`~mauv.sim.system.System` as one compiled ``lax.scan``.

Time. The run has ``N = round(duration_s / base_dt)`` base ticks ``k = 0 … N−1`` at times
``t_k = k·base_dt``. On tick ``k`` the blocks run in list order; block ``i`` updates (calls
``step(params, state, inputs, t_k)``) when ``k % system.divisors[i] == 0`` and otherwise holds its
state and outputs (sample-and-hold). Inputs read the latest output of their source (see
:mod:`mauv.sim.system`); outputs are zeros before a block's first update.

Logging convention. The ticks are grouped in chunks of ``log_every`` (``N`` must be a multiple of
it). Record ``r`` holds every block's outputs as they are *after the last tick* of chunk ``r``,
``k_r = (r+1)·log_every − 1``, and is stamped with that tick's time ``t = k_r·base_dt``. With
``log_every=1`` the records are the outputs of ticks ``0 … N−1`` at ``t = 0, base_dt, …``; in
general the log equals the every-tick log sliced ``[log_every−1::log_every]``.

Randomness. ``key`` is split into one subkey per block, in list order, and block ``i``'s state is
``init(params[name], subkeys[i])`` unless ``initial_states`` gives it (its subkey is then unused,
so the other blocks' keys do not change). The same key gives bit-identical results.

Divergence guard. After every update the runner checks that all floating leaves of the block's
new state are finite and that ``block.health(params, state) == 0``. The first failure records
(tick, block index, code: :data:`NONFINITE` or the health code) and freezes the whole system: the
failing update's state is kept, nothing updates afterwards. :func:`simulate` then raises
:class:`SimulationDiverged` carrying the result truncated to the records logged before the
failing tick; :func:`simulate_batch` never raises and reports per-member status instead.

Early stop. With ``stop=StopRule(signal, after_s, check_every)`` the ticks are grouped further into
segments of ``check_every`` records (or of the largest number below it that divides the run's
records); at the end of each segment the runner reads the held output
``signal`` ("block.output"). A run is *finished* once that signal has been > 0.5 at a segment's end
and ``after_s`` more seconds have been simulated since that end (a failed run is finished too);
from the next segment on nothing updates any more and the run ends there: the result keeps only the
records simulated (``time`` is shorter than ``duration_s``). A batch ends when every member is
finished (the members' flags are summed over the vmapped axis, so the test is one branch for the
whole batch): members that finished earlier keep simulating until then, as without the rule.

Performance (same semantics). The leading blocks due on every tick (the *head*, e.g. the plant)
run unconditionally; the others run in groups of consecutive equal-rate blocks, each under one
``lax.cond``, inside one ``lax.cond`` "any of them due", and the scan carries the states and held
outputs packed into a few flat vectors (:func:`_schedule`, :class:`_Packing`). Whatever a block's
``step`` and ``health`` compute from the parameters alone is evaluated once per run, outside the
scan (:func:`_staged_update`). With the mixer and EKF kernels they took the SITL closed loop from
≈ 8× to ≈ 14× real time on one core (docs/benchmarks.md, "SITL speed").

Compilation. :func:`_compiled` caches one jitted function per ``(system, number of records,
log_every, batch layout)`` (``functools.lru_cache``; a ``System`` is hashable), and ``jax.jit``
caches its trace per argument shapes and dtypes, so new parameter values of the same shapes reuse
the compiled scan. A new duration or ``log_every`` compiles again (the scan length is static).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Collection, Mapping, Sequence
from typing import Any

import jax
import jax.extend
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from mauv.sim.system import System, WiringError

Array = Any
NONFINITE = -1
"""Failure code of a non-finite state leaf (health codes are positive)."""
BATCH_AXIS = "members"
"""Name of the vmapped axis of :func:`simulate_batch` (the early stop sums over it)."""


@dataclasses.dataclass(frozen=True)
class StopRule:
    """End a run early (module docstring, "Early stop"): once the held output ``signal``
    ("block.output") has been > 0.5 at the end of a segment of ``check_every`` records (at most:
    the largest number of records up to it that divides the run's) and ``after_s`` seconds more
    have been simulated."""

    signal: str
    after_s: float = 0.0
    check_every: int = 1

    def __post_init__(self) -> None:
        block, _, output = self.signal.partition(".")
        if not (block and output):
            raise ValueError(f"StopRule: signal = {self.signal!r}: must be 'block.output'")
        if not (isinstance(self.after_s, (int, float)) and math.isfinite(self.after_s) and self.after_s >= 0):
            raise ValueError(f"StopRule: after_s = {self.after_s!r}: must be a finite number of seconds >= 0")
        if not (isinstance(self.check_every, int) and self.check_every >= 1):
            raise ValueError(f"StopRule: check_every = {self.check_every!r}: must be an integer >= 1 (records)")


class SimulationDiverged(RuntimeError):
    """A block's state became non-finite or unhealthy; ``.result`` is the truncated run."""

    def __init__(self, message: str, result: SimResult):
        super().__init__(message)
        self.result = result


@dataclasses.dataclass(frozen=True)
class RunStatus:
    """Outcome of a run: arrays of shape ``()`` for one run, ``(B,)`` for a batch.

    ``failed`` (bool); where it is set, ``tick`` is the failing tick, ``time`` its time (s),
    ``block`` the index of the failing block in ``system.blocks`` and ``code`` :data:`NONFINITE`
    or the block's health code. Elsewhere ``tick`` and ``block`` are −1, ``code`` 0, ``time`` NaN.
    """

    failed: np.ndarray
    tick: np.ndarray
    block: np.ndarray
    code: np.ndarray
    time: np.ndarray


@dataclasses.dataclass(frozen=True)
class SimResult:
    """Logged signals and final states of one run or of a batch.

    ``time`` (records,) s, see the module's logging convention. ``signals["block.output"]`` has
    shape ``(records, *signal_shape)``, or ``(B, records, *signal_shape)`` for a batch.
    ``final_states[name]`` is each block's state after the last tick (after the failing update if
    the run diverged), as JAX pytrees usable as ``initial_states``.
    """

    time: np.ndarray
    signals: dict[str, np.ndarray]
    final_states: dict[str, Any]
    status: RunStatus
    system: System
    log_every: int

    @property
    def batched(self) -> bool:
        return self.status.failed.ndim == 1

    @property
    def record_ticks(self) -> np.ndarray:
        """The base tick index at which each record was taken."""
        return (np.arange(len(self.time)) + 1) * self.log_every - 1

    @property
    def valid(self) -> np.ndarray:
        """Mask of the records taken before the failure (all true for a healthy run).

        Shape ``(records,)`` or ``(B, records)``; records at and after a failure hold frozen values.
        """
        failed, tick = self.status.failed[..., None], self.status.tick[..., None]
        return ~failed | (self.record_ticks < tick)

    @property
    def labels(self) -> dict[str, tuple[str, ...]]:
        """Component labels ``{"block.output": labels}`` from the blocks' ``output_labels``."""
        blocks = self.system.blocks
        return {f"{b.name}.{out}": tuple(names) for b in blocks for out, names in b.output_labels.items()}

    def member(self, i: int) -> SimResult:
        """Member ``i`` of a batch as a single-run result, truncated before its failure if any."""
        if not self.batched:
            raise ValueError("member() needs a batched result (from simulate_batch)")
        one = SimResult(
            time=self.time,
            signals={name: v[i] for name, v in self.signals.items()},
            final_states=jax.tree.map(lambda x: x[i], self.final_states),
            status=RunStatus(*(np.asarray(v[i]) for v in dataclasses.astuple(self.status))),
            system=self.system,
            log_every=self.log_every,
        )
        return one.truncated()

    def truncated(self) -> SimResult:
        """This single-run result keeping only the records taken before the failure."""
        if self.batched:
            raise ValueError("truncated() needs a single run; use result.member(i)")
        n = int(self.valid.sum())
        signals = {name: v[:n] for name, v in self.signals.items()}
        return dataclasses.replace(self, time=self.time[:n], signals=signals)

    def failure_message(self) -> str | None:
        """What went wrong in a single run (time, block, reason, its state), or None if healthy."""
        status = self.status
        if self.batched:
            raise ValueError("failure_message() needs a single run; use result.member(i)")
        if not status.failed:
            return None
        block = self.system.blocks[int(status.block)]
        code = int(status.code)
        if code == NONFINITE:
            what = "its state became non-finite"
        else:
            what = f"fault {code}: {block.describe_fault(code)}"
        leaves, _ = jax.tree_util.tree_flatten_with_path(self.final_states[block.name])
        values = "\n".join(
            f"  {jax.tree_util.keystr(path, simple=True, separator='.') or 'state'} = {_show(v)}"
            for path, v in leaves
        )
        return (
            f"simulation diverged at t = {float(status.time):.6g} s (tick {int(status.tick)}) in block "
            f"{block.name!r} ({type(block).__name__}): {what}. Its state after that update:\n{values}"
        )

    def to_columns(self, labels: Mapping[str, Sequence[str]] | None = None) -> dict[str, np.ndarray]:
        """One 1-D column per signal component (single runs only).

        Scalar signals keep their name ``"block.output"``. A vector signal becomes
        ``"block.output.<label>"`` with the labels from ``labels`` (overriding the blocks'
        ``output_labels``; their count must match), else the component index ``0, 1, …``. Signals
        of two or more dimensions become ``"block.output.<i>_<j>…"`` (row-major).
        """
        if self.batched:
            raise ValueError("to_columns() needs a single run; use result.member(i)")
        labels = {**self.labels, **(labels or {})}
        columns: dict[str, np.ndarray] = {}
        for name, values in self.signals.items():
            names = column_names(name, values.shape[1:], labels.get(name))
            columns.update(zip(names, values.reshape(len(values), -1).T))
        return columns


def _show(value: Any) -> str:
    """A state leaf as compact NumPy text (PRNG keys as their raw key data)."""
    if jnp.issubdtype(jnp.asarray(value).dtype, jax.dtypes.prng_key):
        value = jax.random.key_data(value)
    return np.array2string(np.asarray(value), precision=6, threshold=24)


def column_names(signal: str, shape: tuple[int, ...], labels: Sequence[str] | None = None) -> list[str]:
    """Column names of ``signal`` with component ``shape`` (the rule of :meth:`SimResult.to_columns`)."""
    if not shape:
        return [signal]
    if labels is None:
        return [f"{signal}." + "_".join(map(str, idx)) for idx in np.ndindex(shape)]
    if not (len(shape) == 1 and len(labels) == shape[0] == len(set(labels))):
        raise ValueError(
            f"labels {tuple(labels)} for signal {signal!r} of component shape {shape}: labels name the "
            f"components of a vector signal, one distinct label each"
        )
    return [f"{signal}.{label}" for label in labels]


#: How many times a run reports its progress (``progress=`` of :func:`simulate`).
PROGRESS_REPORTS = 100
_progress_hook: list = [None]


def _report_progress(t_s) -> None:
    hook = _progress_hook[0]
    if hook is not None:
        hook(float(t_s))


def simulate(
    system: System,
    params: Mapping[str, Any],
    duration_s: float,
    key: Array,
    *,
    log_every: int = 1,
    initial_states: Mapping[str, Any] | None = None,
    progress: Callable[[float], None] | None = None,
    stop: StopRule | None = None,
) -> SimResult:
    """Run ``system`` for ``duration_s`` with ``params[block_name]`` and PRNG ``key``.

    Returns the :class:`SimResult`; raises :class:`SimulationDiverged` (with the truncated result
    in ``.result``) if a block's state became non-finite or its ``health`` non-zero, and
    :class:`~mauv.sim.system.WiringError` if a connection names an output its source lacks.
    ``progress(t_s)``: called from the compiled run about :data:`PROGRESS_REPORTS` times with the
    simulated time reached (a host callback; the same compiled scan serves runs without one).
    ``stop``: end the run early (:class:`StopRule`, module docstring).
    """
    result = _simulate(system, params, duration_s, key, log_every, initial_states, None, progress, stop)
    if result.status.failed:
        truncated = result.truncated()
        raise SimulationDiverged(truncated.failure_message(), truncated)
    return result


def simulate_batch(
    system: System,
    params: Mapping[str, Any],
    duration_s: float,
    keys: Array,
    *,
    log_every: int = 1,
    initial_states: Mapping[str, Any] | None = None,
    shared: Collection[str] = (),
    progress: Callable[[float], None] | None = None,
    stop: StopRule | None = None,
) -> SimResult:
    """:func:`simulate` vmapped over a leading batch axis of size ``B``.

    Every leaf of ``params`` (except those of the blocks named in ``shared``, which all members
    use unbatched) and of ``initial_states`` has a leading batch dimension, and ``keys`` holds ``B``
    keys (shape ``(B, 2)`` raw or ``(B,)`` typed). Signals have shape ``(B, records, …)``. A
    diverged member does not raise: see ``result.status`` (per member) and ``result.valid``. The
    members are split over the backend's devices (:func:`_run_split`; on a CPU one device per core).
    With ``stop`` the batch ends when every member is finished (module docstring, "Early stop").
    """
    unknown = set(shared) - set(system.names)
    if unknown:
        raise ValueError(f"shared: unknown blocks {sorted(unknown)} (blocks: {', '.join(system.names)})")
    return _simulate(system, params, duration_s, keys, log_every, initial_states, frozenset(shared), progress, stop)


def lower_batch(
    system: System,
    params: Mapping[str, Any],
    duration_s: float,
    keys: Array,
    *,
    log_every: int = 1,
    initial_states: Mapping[str, Any] | None = None,
    shared: Collection[str] = (),
    stop: StopRule | None = None,
):
    """The ``jax.stages.Lowered`` program :func:`simulate_batch` would compile for these arguments
    (for inspection: ``.as_text()`` is its StableHLO, e.g. to check it has no LAPACK custom calls,
    :mod:`mauv.core.linalg`)."""
    params, initial_states, n_records = _prepare(system, params, duration_s, log_every, initial_states, stop)
    return _compiled(system, n_records, log_every, frozenset(shared), stop).lower(params, keys, initial_states)


def _prepare(system, params, duration_s, log_every, initial_states, stop=None):
    """Checked ``(params, initial_states)`` by block and the number of records of a run."""
    params = _by_block(system, params, "params", require_all=True)
    initial_states = _by_block(system, initial_states or {}, "initial_states", require_all=False)
    n_ticks = round(duration_s / system.base_dt)
    if log_every < 1 or n_ticks < log_every or n_ticks % log_every:
        raise ValueError(
            f"duration_s={duration_s} is {n_ticks} ticks of {system.base_dt} s, which must be a positive "
            f"multiple of log_every={log_every}"
        )
    if stop is not None and stop.signal.partition(".")[0] not in system.names:
        raise ValueError(f"stop: signal {stop.signal!r}: no block {stop.signal.partition('.')[0]!r} "
                         f"(blocks: {', '.join(system.names)})")
    return params, initial_states, n_ticks // log_every


def _simulate(system, params, duration_s, key, log_every, initial_states, shared, progress=None,
              stop=None) -> SimResult:
    params, initial_states, n_records = _prepare(system, params, duration_s, log_every, initial_states, stop)
    run = _compiled(system, n_records, log_every, shared, stop)
    _progress_hook[0] = progress
    try:
        if shared is None:
            final_states, signals, fail, simulated = run(params, key, initial_states)
        else:
            final_states, signals, fail, simulated = _run_split(run, params, key, initial_states, shared)
        failed, tick, block, code = (np.asarray(fail[k]) for k in ("failed", "tick", "block", "code"))
        jax.effects_barrier()
    finally:
        _progress_hook[0] = None
    status = RunStatus(failed, tick, block, code, np.where(failed, tick * system.base_dt, np.nan))
    # the records simulated (all of them without an early stop; the same for every member)
    n = int(np.asarray(simulated).reshape(-1)[0])
    time = ((np.arange(n) + 1) * log_every - 1) * system.base_dt
    cut = (slice(None), slice(0, n)) if shared is not None else slice(0, n)
    signals = {name: np.asarray(v)[cut] for name, v in signals.items()}
    return SimResult(time, signals, final_states, status, system, log_every)


def _run_split(run, params, keys, initial_states, shared):
    """``run`` on a batch split over the default backend's devices (one per CPU core,
    :func:`mauv.core.config.use_cpu_cores`; with one device, as it is). The members are independent,
    so each device runs its share without talking to the others. A batch that does not divide is
    padded with copies of member 0, which are dropped from the results."""
    devices = jax.devices()
    b = len(keys)
    if len(devices) == 1:
        return run(params, keys, initial_states)
    pad = -b % len(devices)
    grow = (lambda a: jnp.concatenate([a, jnp.repeat(a[:1], pad, axis=0)])) if pad else (lambda a: a)
    mesh = Mesh(np.array(devices), ("batch",))
    split, whole = NamedSharding(mesh, PartitionSpec("batch")), NamedSharding(mesh, PartitionSpec())

    def place(tree, sharding):
        return jax.tree.map(lambda a: jax.device_put(grow(jnp.asarray(a)) if sharding is split else a, sharding), tree)

    params = {n: place(p, whole if n in shared else split) for n, p in params.items()}
    out = run(params, place(keys, split), place(initial_states, split))
    return jax.tree.map(lambda a: a[:b], out) if pad else out


def _by_block(system: System, values: Mapping[str, Any], what: str, require_all: bool) -> dict[str, Any]:
    missing = [n for n in system.names if n not in values] if require_all else []
    unknown = [n for n in values if n not in system.names]
    if missing or unknown:
        raise ValueError(
            f"{what}: missing blocks {missing}, unknown blocks {unknown} (blocks: {', '.join(system.names)})"
        )
    return {n: values[n] for n in system.names if n in values}


@functools.lru_cache(maxsize=64)
def _compiled(system: System, n_records: int, log_every: int, shared: frozenset[str] | None,
              stop: StopRule | None = None):
    """The jitted run ``(params, key, initial_states) -> (final_states, signals, fail, simulated)``
    (``simulated``: the number of records simulated, :func:`_run`).

    ``shared is None``: one run; otherwise vmapped (axis :data:`BATCH_AXIS`) over a leading axis of
    everything except the params of the blocks in ``shared``.
    """
    run = functools.partial(_run, system, n_records, log_every, stop, None if shared is None else BATCH_AXIS)
    if shared is not None:
        run = jax.vmap(run, in_axes=({n: None if n in shared else 0 for n in system.names}, 0, 0),
                       axis_name=BATCH_AXIS)
    return jax.jit(run)


def _run(system: System, n_records: int, log_every: int, stop: StopRule | None, batch_axis: str | None,
         params: dict, key: Array, initial_states: dict):
    """One run, traced: init the states, find the output shapes, scan the chunks of ticks (in
    segments that end the run early, with ``stop``; ``batch_axis``: the vmapped axis a batch's
    finished flags are summed over). Returns the final states, the signals, the failure record and
    the number of records simulated.

    Layout of the scan carry (performance; the semantics are those of the module docstring): the
    blocks are split into the *head*, the leading blocks due on every tick, and the *tail*; the
    states and the held outputs of each part travel packed into one flat vector per dtype
    (:class:`_Packing`). A tick runs the head unconditionally, then, if any tail block is due,
    the tail's runs of equal-rate blocks, each under its own ``lax.cond`` (:func:`_schedule`).
    XLA copies every array a conditional passes through unchanged, so a carry of a few vectors
    instead of a few hundred leaves keeps a tick on which no tail block is due nearly free.
    """
    blocks = system.blocks
    keys = jax.random.split(key, len(blocks))
    states = tuple(
        initial_states[b.name] if b.name in initial_states else b.init(params[b.name], keys[i])
        for i, b in enumerate(blocks)
    )
    states = jax.tree.map(jnp.asarray, states)
    specs = _output_specs(system, params, states)
    outputs = tuple({name: jnp.zeros(s.shape, s.dtype) for name, s in spec.items()} for spec in specs)
    no_tick = jnp.asarray(-1, dtype=int)
    fail = {"failed": jnp.asarray(False), "tick": no_tick, "block": jnp.int32(-1), "code": jnp.int32(0)}
    updates = [
        _staged_update(block, params[block.name], states[i], _input_specs(system, i, specs))
        for i, block in enumerate(blocks)
    ]

    def run_block(i, k, states, outputs, fail):
        """Update block ``i`` on tick ``k`` (it is due) in place in the lists; returns ``fail``."""
        inputs = {name: outputs[src][out] for name, (src, out) in system.sources[i].items()}
        states[i], outputs[i], code = updates[i](k * system.base_dt, fail["failed"], states[i], outputs[i], inputs)
        new = code != 0  # only a due update can fail, and only before the first failure
        return {
            "failed": fail["failed"] | new,
            "tick": jnp.where(new, k, fail["tick"]),
            "block": jnp.where(new, i, fail["block"]),
            "code": jnp.where(new, code, fail["code"]),
        }

    n_head, runs = _schedule(system)
    head_s, head_o = _Packing(states[:n_head]), _Packing(outputs[:n_head])
    tail_s, tail_o = _Packing(states[n_head:]), _Packing(outputs[n_head:])

    def run_due(d, members, k, states, outputs, fail):
        """The blocks of one run (consecutive tail blocks of divisor ``d``) on tick ``k``."""

        def due(states, outputs, fail):
            states, outputs = list(states), list(outputs)
            for i in members:
                fail = run_block(i, k, states, outputs, fail)
            return [states[i] for i in members], [outputs[i] for i in members], fail

        def hold(states, outputs, fail):
            return [states[i] for i in members], [outputs[i] for i in members], fail

        # the predicate is the tick alone, never batched, so under vmap the cond stays a real branch
        # and a slow block costs nothing between its updates (a predicate that also read the
        # per-member failure flag would turn into a select that runs every block on every tick);
        # a failed member's update is computed and discarded instead
        new_s, new_o, fail = (due if d == 1 else functools.partial(lax.cond, k % d == 0, due, hold))(
            states, outputs, fail
        )
        for i, s_i, o_i in zip(members, new_s, new_o):
            states[i], outputs[i] = s_i, o_i
        return fail

    def tick(carry, k):
        hs, ho, ts, to, fail = carry
        states = list(head_s.unpack(hs)) + [None] * (len(blocks) - n_head)
        outputs = list(head_o.unpack(ho)) + list(tail_o.unpack(to))
        for i in range(n_head):
            fail = run_block(i, k, states, outputs, fail)
        head_outputs = outputs[:n_head]

        def tail(ts, to, fail):
            states = [None] * n_head + list(tail_s.unpack(ts))
            outputs = head_outputs + list(tail_o.unpack(to))
            for d, members in runs:
                fail = run_due(d, members, k, states, outputs, fail)
            return tail_s.pack(states[n_head:]), tail_o.pack(outputs[n_head:]), fail

        if runs:
            divisors = sorted({d for d, _ in runs})
            any_due = functools.reduce(jnp.logical_or, [k % d == 0 for d in divisors])
            ts, to, fail = lax.cond(any_due, tail, lambda ts, to, fail: (ts, to, fail), ts, to, fail)
        return (head_s.pack(states[:n_head]), head_o.pack(head_outputs), ts, to, fail), None

    report_every = max(1, n_records // PROGRESS_REPORTS)

    def chunk(carry, r):
        carry, _ = lax.scan(tick, carry, r * log_every + jnp.arange(log_every, dtype=int))
        lax.cond((r + 1) % report_every == 0,
                 lambda: jax.debug.callback(_report_progress, (r + 1) * log_every * system.base_dt),
                 lambda: None)
        return carry, (carry[1], carry[3])

    carry = (head_s.pack(states[:n_head]), head_o.pack(outputs[:n_head]), tail_s.pack(states[n_head:]),
             tail_o.pack(outputs[n_head:]), fail)
    if stop is None:
        (hs, _, ts, _, fail), (ho, to) = lax.scan(chunk, carry, jnp.arange(n_records, dtype=int))
        simulated = jnp.asarray(n_records)
    else:
        (hs, _, ts, _, fail), (ho, to), simulated = _scan_until(
            chunk, carry, n_records, log_every * system.base_dt, stop, batch_axis,
            _held_signal(system, stop.signal, specs, n_head, head_o, tail_o))
    states = tuple(head_s.unpack(hs)) + tuple(tail_s.unpack(ts))
    records = tuple(head_o.unpack(ho)) + tuple(tail_o.unpack(to))
    signals = {f"{b.name}.{name}": v for b, rec in zip(blocks, records) for name, v in rec.items()}
    return dict(zip(system.names, states)), signals, fail, simulated


def _held_signal(system: System, signal: str, specs: list, n_head: int, head_o, tail_o):
    """A function of the scan carry of :func:`_run` that returns the held output ``signal``
    ("block.output"); a ValueError names an output the block does not have."""
    name, _, output = signal.partition(".")
    i = system.names.index(name)
    if output not in specs[i]:
        raise ValueError(f"stop: signal {signal!r}: block {name!r} has no output {output!r} "
                         f"(outputs: {', '.join(specs[i])})")
    if i < n_head:
        return lambda carry: head_o.unpack(carry[1])[i][output]
    return lambda carry: tail_o.unpack(carry[3])[i - n_head][output]


def _scan_until(chunk, carry, n_records: int, record_dt: float, stop: StopRule, batch_axis, signal_of):
    """``lax.scan(chunk, carry, records)`` in segments of ``stop.check_every`` records that stop
    updating once the run (every member of a batch) is finished (module docstring, "Early stop").
    A finished segment repeats the held outputs as its records (the caller drops them). Returns the
    final carry, the records and how many of them were simulated."""
    per = max(d for d in range(1, min(stop.check_every, n_records) + 1) if n_records % d == 0)

    def segment(c, g):
        carry, since, finished, simulated = c

        def live(carry):
            return lax.scan(chunk, carry, g * per + jnp.arange(per, dtype=int))

        def frozen(carry):
            return carry, jax.tree.map(lambda v: jnp.broadcast_to(v, (per, *v.shape)), (carry[1], carry[3]))

        # the predicate is unbatched (a sum over the members), so this stays one branch under vmap
        carry, ys = lax.cond(finished, frozen, live, carry)
        simulated = simulated + jnp.where(finished, 0, per)
        t_end = (g + 1) * per * record_dt
        since = jnp.where((since < 0) & jnp.any(signal_of(carry) > 0.5), t_end, since)
        member_done = carry[4]["failed"] | ((since >= 0) & (t_end - since >= stop.after_s - 0.5 * record_dt))
        finished = member_done if batch_axis is None else lax.psum(jnp.where(member_done, 0, 1), batch_axis) == 0
        return (carry, since, finished, simulated), ys

    start = (carry, jnp.asarray(-1.0), jnp.asarray(False), jnp.asarray(0))
    (carry, _, _, simulated), ys = lax.scan(segment, start, jnp.arange(n_records // per, dtype=int))
    return carry, jax.tree.map(lambda v: v.reshape(n_records, *v.shape[2:]), ys), simulated


class _Packing:
    """Static layout of a pytree of arrays packed into one flat vector per dtype.

    ``pack(tree)`` → ``{dtype name: vector}``; ``unpack(vectors)`` → the tree, where the vectors may
    carry leading axes (records of a scan: leaves then get the same leading axes). Typed PRNG keys
    travel as their key data (``jax.random.key_data``) and are wrapped again on unpacking.
    """

    def __init__(self, tree: Any):
        leaves, self.treedef = jax.tree.flatten(tuple(tree) if isinstance(tree, list) else tree)
        self.slots = []  # (group, start, size, shape, key impl or None) per leaf
        sizes: dict[str, int] = {}
        for x in leaves:
            impl = None
            if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
                impl = jax.random.key_impl(x)
                x = jax.random.key_data(x)
            group = jnp.dtype(x.dtype).name
            size = math.prod(x.shape)
            self.slots.append((group, sizes.get(group, 0), size, x.shape, impl))
            sizes[group] = sizes.get(group, 0) + size
        self.groups = tuple(sorted(sizes))

    def pack(self, tree: Any) -> dict[str, Array]:
        parts: dict[str, list] = {g: [] for g in self.groups}
        tree = tuple(tree) if isinstance(tree, list) else tree  # the blocks' parts travel as lists
        for (group, _, _, _, impl), x in zip(self.slots, self.treedef.flatten_up_to(tree)):
            x = jax.random.key_data(x) if impl is not None else jnp.asarray(x)
            parts[group].append(jnp.ravel(x).astype(group))
        return {g: jnp.concatenate(v) if len(v) > 1 else v[0] for g, v in parts.items()}

    def unpack(self, vectors: dict[str, Array]) -> Any:
        leaves = []
        for group, start, size, shape, impl in self.slots:
            v = vectors[group]
            x = v[..., start:start + size].reshape(*v.shape[:-1], *shape)
            leaves.append(jax.random.wrap_key_data(x, impl=impl) if impl is not None else x)
        return self.treedef.unflatten(leaves)


def _schedule(system: System) -> tuple[int, list[tuple[int, tuple[int, ...]]]]:
    """``(n_head, runs)``: the update structure of one tick.

    The *head* is the ``n_head`` leading blocks with divisor 1 (due on every tick, run
    unconditionally). The other blocks form *runs*: maximal sequences of consecutive blocks with
    the same divisor ``d``, ``(d, block indices)`` in list order; a run is one ``lax.cond`` on
    ``k % d == 0`` (none for ``d = 1``), and all runs together sit in one ``lax.cond`` on "any
    run due", so a tick on which only the head is due runs the head alone. Every block's code
    appears once in the compiled program.
    """
    divisors = system.divisors
    n_head = next((i for i, d in enumerate(divisors) if d != 1), len(divisors))
    runs: list[tuple[int, tuple[int, ...]]] = []
    for i in range(n_head, len(divisors)):
        if runs and runs[-1][0] == divisors[i]:
            runs[-1] = (divisors[i], runs[-1][1] + (i,))
        else:
            runs.append((divisors[i], (i,)))
    return n_head, runs


def _input_specs(system: System, i: int, specs: list) -> dict[str, jax.ShapeDtypeStruct]:
    return {name: specs[src][out] for name, (src, out) in system.sources[i].items()}


#: Pre-compute the parameter-only part of every block's step once per run (see _staged_update).
HOIST_PARAMETER_WORK = True


def _staged_update(block, params, state, input_specs):
    """``update(t, frozen, state, held, inputs) -> (state, outputs, code)``: one ``step`` of
    ``block`` with its dtypes kept, its health and failure code (0 if healthy; ``frozen``: the run
    has already failed, the old state and outputs are kept and the code is 0).

    Parameters are constant over a run, so whatever ``step`` and ``health`` compute from the
    parameters alone (allocation matrices and their pseudo-inverses, mount rotations, mass sums,
    noise constants …) is the same on every tick. The step is traced once to a jaxpr and split by
    data dependence (JAX partial evaluation, the machinery behind ``jax.linearize``): the part
    that depends on the parameters only is evaluated here, once, outside the scan; the tick
    evaluates the rest with those values as inputs. The arithmetic is the same operations on the
    same values (results can differ from an unsplit step in the last bits where XLA fuses
    differently). Falls back to the plain step if the split is not possible.
    """
    p_leaves, p_tree = jax.tree.flatten(params)

    def full(p_leaves, state, inputs, t):
        p = jax.tree.unflatten(p_tree, p_leaves)
        new_state, new_out = block.step(p, state, inputs, t)
        new_state = jax.tree.map(lambda new, old: jnp.asarray(new, old.dtype), new_state, state)
        return new_state, new_out, jnp.asarray(block.health(p, new_state), jnp.int32)

    evaluate = functools.partial(full, p_leaves)
    if HOIST_PARAMETER_WORK and p_leaves:
        try:
            evaluate = _hoisted(full, p_leaves, state, input_specs)
        except Exception:  # noqa: BLE001  (an exotic primitive: run the plain step)
            pass

    def update(t, frozen, state, held, inputs):
        new_state, new_out, health = evaluate(state, inputs, t)
        new_state = jax.tree.map(lambda new, old: jnp.where(frozen, old, new), new_state, state)
        new_out = {name: jnp.where(frozen, v, jnp.asarray(new_out[name], v.dtype)) for name, v in held.items()}
        code = jnp.where(_all_finite(new_state), health, NONFINITE)
        return new_state, new_out, jnp.where(frozen, jnp.int32(0), code)

    return update


def _hoisted(full, p_leaves, state, input_specs):
    """``full`` split into its parameter-only part, evaluated now, and the per-tick rest."""
    from jax._src.interpreters import partial_eval as pe

    abstract = functools.partial(jax.tree.map, lambda x: jax.ShapeDtypeStruct(jnp.shape(x), jnp.asarray(x).dtype))
    t_spec = jax.ShapeDtypeStruct((), jnp.result_type(float))
    closed, out_shape = jax.make_jaxpr(full, return_shape=True)(abstract(p_leaves), abstract(state), input_specs, t_spec)
    n_known = len(p_leaves)
    unknowns = [False] * n_known + [True] * (len(closed.in_avals) - n_known)
    known, rest, _, _ = pe.partial_eval_jaxpr_nounits(closed, unknowns, instantiate=True)
    residuals = jax.extend.core.jaxpr_as_fun(known)(*p_leaves)
    run_rest = jax.extend.core.jaxpr_as_fun(rest)
    out_tree = jax.tree.structure(out_shape)

    def evaluate(state, inputs, t):
        return jax.tree.unflatten(out_tree, run_rest(*residuals, *jax.tree.leaves((state, inputs, t))))

    return evaluate


def _all_finite(tree: Any) -> Array:
    leaves = [x for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact)]
    return functools.reduce(jnp.logical_and, [jnp.all(jnp.isfinite(x)) for x in leaves], jnp.bool_(True))


def _layout(tree: Any) -> tuple:
    return jax.tree.structure(tree), [jnp.shape(x) for x in jax.tree.leaves(tree)]


def _output_specs(system: System, params: dict, states: tuple) -> list[dict[str, jax.ShapeDtypeStruct]]:
    """Each block's outputs as ``{name: ShapeDtypeStruct}``, found with ``jax.eval_shape`` of step.

    A block may read a block listed after it (feedback loops), so the shapes are found by
    fixed-point iteration: an input whose source is not known yet is traced as a float scalar, and
    the passes repeat until no block's outputs change. A final strict pass re-traces every block with
    the settled input shapes, letting a block's own error surface, and checks that every connected
    output exists and that ``step`` returns a state shaped like ``init``'s and a dict of arrays.
    """
    blocks = system.blocks
    abstract = functools.partial(jax.tree.map, lambda x: jax.ShapeDtypeStruct(jnp.shape(x), x.dtype))
    scalar = jax.ShapeDtypeStruct((), jnp.result_type(float))

    def trace(i, specs):
        def spec_of(src, out):
            return specs[src].get(out, scalar) if isinstance(specs[src], dict) else scalar

        inputs = {name: spec_of(src, out) for name, (src, out) in system.sources[i].items()}
        step = blocks[i].step
        return jax.eval_shape(step, abstract(params[blocks[i].name]), abstract(states[i]), inputs, scalar)

    def attempt(i, specs):
        try:
            return trace(i, specs)[1]
        except Exception:  # an input is not known yet, or the block is broken (the strict pass tells)
            return None

    specs: list = [None] * len(blocks)
    for _ in range(len(blocks) + 1):
        new = [attempt(i, specs) for i in range(len(blocks))]
        if new == specs:
            break
        specs = new

    for i, block in enumerate(blocks):
        for name, (src, out) in system.sources[i].items():
            if isinstance(specs[src], dict) and out not in specs[src]:
                raise WiringError(
                    f"connection {block.name + '.' + name!r} -> {blocks[src].name + '.' + out!r}: block "
                    f"{blocks[src].name!r} has no output {out!r} (outputs: {', '.join(specs[src]) or 'none'})"
                )

    final = []
    for i, block in enumerate(blocks):
        try:
            new_state, outs = trace(i, specs)
        except Exception as error:
            error.add_note(f"while tracing {block.name!r}.step ({type(block).__name__}) for output shapes")
            raise
        if not (isinstance(outs, dict) and all(isinstance(v, jax.ShapeDtypeStruct) for v in outs.values())):
            raise TypeError(f"block {block.name!r}: step must return outputs as a dict of arrays, got {outs}")
        old = abstract(states[i])
        if _layout(new_state) != _layout(old):
            raise TypeError(f"block {block.name!r}: step returns a state {new_state} unlike init's {old}")
        final.append(outs)
    if final != specs:
        raise WiringError(f"the output shapes of blocks {system.names} do not settle: {final} vs {specs}")
    return final
