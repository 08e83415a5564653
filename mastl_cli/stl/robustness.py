"""Checked spec -> pure JAX robustness functions over trajectories [..., time, 2].

Exact mode is the discrete-time standard robustness rtamt computes: a window is cut off at the
end of the trace, an empty window gives -inf (eventually) or +inf (always), `not` negates,
`a -> b` is max(-a, b), and `phi until[a, b] psi` at t is the max over t' in [t+a, t+b] of
min(psi(t'), min over t'' in [t, t') of phi(t'')).

Smooth mode replaces every max and min by a differentiable one at a temperature tau:
  - "logsumexp": max ~ log(sum exp(tau x)) / tau. It overestimates max by at most
    log(n) / tau for n values and min by at most the same below; see `smooth_error_bound`.
  - "softmax": max ~ sum(x * softmax(tau x)), the softmax-weighted mean the paper's code used
    (hardness 3). It never exceeds the max.
Both tend to the exact value as tau grows. To keep values and gradients finite, smooth mode
stands in -BIG / +BIG for the infinities of empty windows and the constants false / true.

Costs: eventually, always and (exact) until are O(T) per operator with windowed reductions
(van Herk / Gil-Werman blocks and associative scans), never a T x T mask, except that a
window of at most SHORT_WINDOW steps reduces its shifted copies (O(T * width), faster at that
size); smooth bounded until is O(T * (b - a)) by its recurrence. The robustness at t = 0
(what planning reads) evaluates each operator only at the first times its parent reads:
under the formula's boolean top that is t = 0 alone (one reduction for eventually and
always, O(b - a) for until), under eventually[a, b] the first b + 1 times, and so on down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Literal

import jax
import jax.numpy as jnp
from jax import Array, lax

from mastl_cli.dsl import spec as s
from mastl_cli.errors import TraceError

SmoothOperator = Literal["logsumexp", "softmax"]
SMOOTH_OPERATORS: tuple[str, ...] = ("logsumexp", "softmax")
BIG = 1e9  # smooth mode's stand-in for infinity: far beyond any distance, finite in float32
# Windows up to this width reduce `width` shifted copies elementwise: XLA fuses them into one
# loop, where the blocks' associative scans cost dozens of small ops and their gradients; on
# the CPU that made refinement's gradient 3-5x slower at the paper's T = 15-30
# (bench/notes/2026-12-17-refine-time.md). Wider windows keep the O(T) blocks.
SHORT_WINDOW = 32
# An until read at t = 0 alone unrolls its recurrence over its window up to this length: a
# few fused elementwise ops per step on [batch] vectors; longer ones (long traces) keep the
# trace's loop, whose graph does not grow with the window
UNROLLED_UNTIL = 128


# A reduction is a commutative monoid over "lifted" values: lift, combine, then lower back.
@dataclass(frozen=True)
class _MaxReduction:
    lift: Callable
    combine: Callable
    lower: Callable
    bottom: float  # the value whose lift is the identity (exact: -inf, smooth: -BIG)
    # the max over axis 0 in one reduction: a chain of pairwise combines is as deep as the
    # axis is long, and so is its gradient
    over_axis: Callable


def _exact_max() -> _MaxReduction:
    return _MaxReduction(lambda x: x, jnp.maximum, lambda v: v, -jnp.inf,
                         lambda x: jnp.max(x, axis=0))


def _logsumexp_max(temperature) -> _MaxReduction:
    return _MaxReduction(lambda x: x * temperature, jnp.logaddexp, lambda v: v / temperature,
                         -BIG, lambda x: _peak(x) + jnp.log(jnp.sum(_weights(x, temperature),
                                                                   axis=0)) / temperature)


def _softmax_max(temperature) -> _MaxReduction:
    # (log-weight m, weight sum w, weighted value sum u), stabilised by the running max of m
    def combine(first, second):
        m1, w1, u1 = first
        m2, w2, u2 = second
        m = jnp.maximum(m1, m2)
        e1, e2 = jnp.exp(m1 - m), jnp.exp(m2 - m)
        return m, w1 * e1 + w2 * e2, u1 * e1 + u2 * e2

    return _MaxReduction(lambda x: (x * temperature, jnp.ones_like(x), x), combine,
                         lambda v: v[2] / v[1], -BIG, lambda x: _softmax_mean(x, temperature))


def _softmax_mean(stacked, temperature):
    weights = _weights(stacked, temperature)
    return jnp.sum(stacked * weights, axis=0) / jnp.sum(weights, axis=0)


def _peak(stacked):
    return lax.stop_gradient(jnp.max(stacked, axis=0))


def _weights(stacked, temperature):
    """exp(tau (x - max x)) over axis 0. Scaling the differences, not x: jitted on the CPU,
    log(sum(exp(tau x - max))) + max overflows to inf at tau x ~ 1e13 (tau 1e4, x = BIG)."""
    return jnp.exp((stacked - _peak(stacked)) * temperature)


class _Semantics:
    """max/min over a stacked axis and over time windows, for one mode."""

    def __init__(self, reduction: _MaxReduction, exact: bool):
        self.reduction = reduction
        self.exact = exact
        self.infinity = jnp.inf if exact else BIG

    def max(self, stacked):  # reduce axis 0
        return self.reduction.over_axis(stacked)

    def min(self, stacked):
        return -self.max(-stacked)

    def max_pair(self, first, second):
        return self.max(jnp.stack([first, second]))

    def min_pair(self, first, second):
        return self.min(jnp.stack([first, second]))

    def shift(self, signal, lower: int, fill):
        """signal[t + lower], filled beyond the end of the trace."""
        return _window(signal, lower, signal.shape[-1], fill)

    def window_max(self, signal, lower: int, upper: int | None, length: int | None = None):
        """max over [t + lower, t + upper] of signal, cut at the end; bottom if empty; at the
        first `length` times t (default all)."""
        r = self.reduction
        n = signal.shape[-1]
        length = n if length is None else length
        if length == 1:  # one window: reduce it at once, whatever its width
            window = signal[..., lower:None if upper is None else upper + 1]
            if window.shape[-1] == 0:
                return jnp.full(signal.shape[:-1] + (1,), r.bottom, signal.dtype)
            return self.max(jnp.moveaxis(window, -1, 0))[..., None]
        if upper is None:
            suffix = _scan_time(r.combine, r.lift(self.shift(signal, lower, r.bottom)),
                                reverse=True)
            return r.lower(suffix)[..., :length]
        width = upper - lower + 1
        if width == 1:
            return _window(signal, lower, length, r.bottom)
        if width <= SHORT_WINDOW:
            return self.max(jnp.stack([_window(signal, lower + j, length, r.bottom)
                                       for j in range(width)]))
        shifted = self.shift(signal, lower, r.bottom)
        blocks = -(-n // width) + 1
        padded = jnp.concatenate(
            [shifted, jnp.full(shifted.shape[:-1] + (blocks * width - n,), r.bottom,
                               shifted.dtype)], axis=-1)
        lifted = jax.tree.map(lambda leaf: leaf.reshape(leaf.shape[:-1] + (blocks, width)),
                              r.lift(padded))
        flat = lambda tree: jax.tree.map(
            lambda leaf: leaf.reshape(leaf.shape[:-2] + (blocks * width,)), tree)
        prefix = flat(_scan_time(r.combine, lifted))
        suffix = flat(_scan_time(r.combine, lifted, reverse=True))
        # window [t, t+width-1] = suffix of t's block + prefix of the next block up to the end;
        # a window that starts a block is that block alone (no double count for logsumexp)
        head = jax.tree.map(lambda leaf: leaf[..., :n], suffix)
        tail = jax.tree.map(lambda leaf: leaf[..., width - 1:width - 1 + n], prefix)
        starts_block = (jnp.arange(n) % width) == 0
        both = r.combine(head, tail)
        merged = jax.tree.map(lambda one, two: jnp.where(starts_block, one, two), head, both)
        return r.lower(merged)[..., :length]

    def window_min(self, signal, lower: int, upper: int | None, length: int | None = None):
        return -self.window_max(-signal, lower, upper, length)

    def until(self, left, right, lower: int, upper: int | None):
        # phi U[a,b] psi (t) = min(always[0, a-1] phi (t), (phi U[0, b-a] psi)(t + a))
        from_lower = self.shift(self.until_from_now(left, right, None if upper is None
                                                    else upper - lower),
                                lower, -self.infinity)
        if lower == 0:
            return from_lower
        return self.min_pair(self.window_min(left, 0, lower - 1), from_lower)

    def until_from_now(self, left, right, width: int | None):
        """phi U[0, width] psi."""
        if self.exact:
            return _exact_until_from_now(left, right, width)
        if width is None:
            return self._smooth_unbounded_until(left, right)

        def widen(_, reach):  # phi U[0, k] psi from phi U[0, k-1] psi
            later = self.shift(reach, 1, -self.infinity)
            return self.max_pair(right, self.min_pair(left, later))

        return lax.fori_loop(0, width, widen, right)

    def _smooth_unbounded_until(self, left, right):
        def back(later, now):
            phi, psi = now
            value = self.max_pair(psi, self.min_pair(phi, later))
            return value, value

        start = jnp.full(left.shape[:-1], -self.infinity, left.dtype)
        moved = (jnp.moveaxis(left, -1, 0), jnp.moveaxis(right, -1, 0))
        _, values = lax.scan(back, start, moved, reverse=True)
        return jnp.moveaxis(values, 0, -1)


def _scan_time(combine, tree, reverse: bool = False):
    """lax.associative_scan along the last axis (which it wants as a non-negative number)."""
    axis = jax.tree.leaves(tree)[0].ndim - 1
    return lax.associative_scan(combine, tree, reverse=reverse, axis=axis)


def _clamp_scan(left, right):
    """U(t) = max(psi(t), min(phi(t), U(t+1))) from the end, U(end+1) = -inf, as a scan.

    Each step is the clamp x -> max(a, min(b, x)) with (a, b) = (psi, phi); clamps compose to
    clamps, so lax.associative_scan evaluates the chain in O(T) work and O(log T) depth.
    """
    def compose(inner, outer):  # outer(inner(x)); the reversed scan feeds later steps first
        a_in, b_in = inner
        a_out, b_out = outer
        return jnp.maximum(a_out, jnp.minimum(b_out, a_in)), jnp.minimum(b_out, b_in)

    reach, _ = _scan_time(compose, (right, left), reverse=True)
    return reach


def _exact_until_from_now(left, right, width: int | None):
    if width is None:
        return _clamp_scan(left, right)
    n = left.shape[-1]
    length = width + 1  # the window [t, t + width] spans at most two blocks of this length
    blocks = -(-n // length) + 1
    pad = lambda x: jnp.concatenate(
        [x, jnp.full(x.shape[:-1] + (blocks * length - n,), -jnp.inf, x.dtype)], axis=-1
    ).reshape(x.shape[:-1] + (blocks, length))
    phi, psi = pad(left), pad(right)
    # within t's block: psi reached before the block ends
    inside = _clamp_scan(phi, psi)
    phi_to_block_end = lax.cummin(phi, axis=phi.ndim - 1, reverse=True)
    # within the next block: psi at e, phi held from the block start up to e - 1
    phi_before = jnp.concatenate(
        [jnp.full(phi.shape[:-1] + (1,), jnp.inf, phi.dtype),
         lax.cummin(phi, axis=phi.ndim - 1)[..., :-1]], axis=-1)
    into_block = lax.cummax(jnp.minimum(psi, phi_before), axis=phi.ndim - 1)
    flat = lambda x: x.reshape(x.shape[:-2] + (blocks * length,))
    inside, phi_to_block_end, into_block = flat(inside), flat(phi_to_block_end), flat(into_block)
    # t at block position j >= 1 reaches positions 0 .. j-1 of the next block
    crossing = jnp.minimum(phi_to_block_end[..., :n], into_block[..., width:width + n])
    starts_block = (jnp.arange(n) % length) == 0
    return jnp.where(starts_block, inside[..., :n], jnp.maximum(inside[..., :n], crossing))


def _safe_norm(delta):
    squared = jnp.sum(delta * delta, axis=-1)
    positive = squared > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1.0)), 0.0)


def _region_robustness(region: s.Region, position, semantics: _Semantics):
    center = jnp.asarray(region.center, position.dtype)
    delta = position - center
    match region:
        case s.Box(size=size):
            half = jnp.asarray(size, position.dtype) / 2
            per_axis = half - jnp.abs(delta)
            return semantics.min(jnp.moveaxis(per_axis, -1, 0))
        case s.Ball(radius=radius):
            return radius - _safe_norm(delta)
        case s.Diamond(radius=radius):
            return radius - jnp.sum(jnp.abs(delta), axis=-1)
    raise TypeError(f"not a region: {region!r}")


def _boolean(formula: s.Formula, recurse: Callable, semantics: _Semantics):
    """not, and, or, -> of their operands' values (recurse), at every time or at one."""
    match formula:
        case s.Not(operand=operand):
            return -recurse(operand)
        case s.And(operands=operands):
            return semantics.min(jnp.stack([recurse(op) for op in operands]))
        case s.Or(operands=operands):
            return semantics.max(jnp.stack([recurse(op) for op in operands]))
        case s.Implies(left=left, right=right):
            return semantics.max(jnp.stack([-recurse(left), recurse(right)]))
    raise TypeError(f"not a boolean operator: {formula!r}")


def _prefix(formula: s.Formula, position, semantics: _Semantics, length: int):
    """Robustness at times 0 .. length - 1, [..., length]: the same values as the whole
    trace's first `length`, computing each operand only as far as its parent's windows reach
    from there (eventually[a, b] at times below m needs its operand below m + b). Planning reads
    t = 0 alone, and a spec's operators under a short-window parent then run on a few times
    instead of the whole trace."""
    recurse = lambda f, m=length: _prefix(f, position, semantics, m)
    n = position.shape[-2]
    reach = lambda upper: n if upper is None else min(n, length + upper)
    match formula:
        case s.Constant(value=value):
            return jnp.full(position.shape[:-2] + (length,),
                            semantics.infinity if value else -semantics.infinity,
                            position.dtype)
        case s.InRegion(region=region):
            return _region_robustness(region, position[..., :length, :], semantics)
        case s.Comparison():
            term = formula.margin
            head = position[..., :length, :]
            return term.coeff_x * head[..., 0] + term.coeff_y * head[..., 1] + term.offset
        case s.Not() | s.And() | s.Or() | s.Implies():
            return _boolean(formula, recurse, semantics)
        case s.Eventually(lower=lower, upper=upper, operand=operand):
            return semantics.window_max(recurse(operand, reach(upper)), lower, upper, length)
        case s.Always(lower=lower, upper=upper, operand=operand):
            return semantics.window_min(recurse(operand, reach(upper)), lower, upper, length)
        case s.Until(lower=lower, upper=upper, left=left, right=right):
            phi, psi = recurse(left, reach(upper)), recurse(right, reach(upper))
            last = n - 1 if upper is None else min(upper, n - 1)  # beyond: past the trace
            if length < n and last - lower < UNROLLED_UNTIL:
                return _until_unrolled(phi, psi, lower, n if upper is None else upper,
                                       length, n, semantics)
            return semantics.until(phi, psi, lower, upper)[..., :length]
    raise TypeError(f"not a formula: {formula!r}")


def _until_unrolled(phi, psi, lower: int, upper: int, length: int, n: int,
                    semantics: _Semantics):
    """phi until[lower, upper] psi at times 0 .. length - 1 (length < n, the trace's length;
    upper >= n: to the end of the trace),
    from phi and psi on their first min(n, length + upper) times: the trace's recurrence
    (_Semantics.until_from_now) run back along the window for every t at once, each step on
    [..., length] slices. The trace's recurrence widens the window at every time, which took
    most of refinement's time on a spec whose until spans the plan; this one does only the
    window's steps. Past the end of the trace the until is -inf, as the trace's shift fills."""
    times = jnp.arange(length)
    bottom = -semantics.infinity
    at = lambda signal, k: _window(signal, k, length, bottom)

    def inside(k, value):  # -inf where t + k is past the trace; no mask where none is
        return value if length + k <= n else jnp.where(times + k < n, value, bottom)

    if upper < n:  # the window's end: psi alone, where the trace reaches it
        later, first = inside(upper, at(psi, upper)), upper - 1
    else:
        later, first = jnp.full(phi.shape[:-1] + (length,), bottom, phi.dtype), n - 1
    for k in range(first, lower - 1, -1):
        later = inside(k, semantics.max_pair(at(psi, k), semantics.min_pair(at(phi, k), later)))
    if lower == 0:
        return later
    return semantics.min_pair(semantics.window_min(phi, 0, lower - 1, length), later)


def _window(signal, start: int, length: int, fill):
    """signal[..., start : start + length], filled beyond its end."""
    part = signal[..., start:start + length]
    missing = length - part.shape[-1]
    if missing == 0:
        return part
    return jnp.concatenate([part, jnp.full(part.shape[:-1] + (missing,), fill, signal.dtype)],
                           axis=-1)


def _semantics(temperature, operator: str, dtype) -> _Semantics:
    if temperature is None:
        return _Semantics(_exact_max(), exact=True)
    tau = jnp.asarray(temperature, dtype)
    if operator == "logsumexp":
        return _Semantics(_logsumexp_max(tau), exact=False)
    if operator == "softmax":
        return _Semantics(_softmax_max(tau), exact=False)
    raise ValueError(f"unknown smooth operator {operator!r}; choose one of "
                     f"{', '.join(SMOOTH_OPERATORS)}")


@dataclass(frozen=True)
class CompiledSpec:
    """Pure robustness functions of one formula; jit, vmap and grad them as you need.

    `temperature=None` is exact mode; a number (or a traced scalar) selects smooth mode with
    `operator`. The time axis is the second to last: [..., time, 2] with (x, y) last.
    """

    formula: s.Formula

    def trace(self, trajectory, temperature=None, operator: SmoothOperator = "logsumexp"):
        """Robustness at every time step: [..., time]."""
        return self._evaluate(lambda formula, position, semantics: _prefix(
            formula, position, semantics, position.shape[-2]), trajectory, temperature, operator)

    def robustness(self, trajectory, temperature=None,
                   operator: SmoothOperator = "logsumexp"):
        """Robustness at t = 0: [...]; the same values as trace(...)[..., 0]."""
        return self._evaluate(lambda *args: _prefix(*args, 1), trajectory, temperature,
                              operator)[..., 0]

    def _evaluate(self, evaluate, trajectory, temperature, operator):
        position = jnp.asarray(trajectory)
        if not jnp.issubdtype(position.dtype, jnp.floating):
            position = position.astype(jnp.float32)
        if position.ndim < 2 or position.shape[-1] != 2 or position.shape[-2] < 1:
            raise TraceError(f"a trajectory must have shape [..., time, 2] with time >= 1; "
                             f"got {tuple(position.shape)}")
        # one batch axis inside: with several, jaxlib 0.10.2's optimising CPU backend
        # miscompiles the softmax gradient (bench/notes/2026-12-16-xla-softmax-gradient.md)
        batch = position.shape[:-2]
        flat = position.reshape((-1,) + position.shape[-2:])
        values = evaluate(self.formula, flat, _semantics(temperature, operator, position.dtype))
        return values.reshape(batch + values.shape[-1:])


def compile_spec(spec: s.Spec | s.Formula) -> CompiledSpec:
    """The robustness functions of a checked spec (or of a bare formula)."""
    return CompiledSpec(spec.formula if isinstance(spec, s.Spec) else spec)


@dataclass(frozen=True)
class CompiledTeam:
    """Each agent's robustness on its own spec, for a team with different tasks: agent i of
    [..., N, time, 2] is scored on members[assignment[..., i]]. The assignment [..., N]
    (member indices) may be a traced array, so that a batch of episodes can mix the team
    differently; every member is evaluated on every agent and each agent's own is kept."""

    members: tuple[CompiledSpec, ...]
    assignment: Array | tuple[int, ...]

    def robustness(self, trajectory, temperature=None,
                   operator: SmoothOperator = "logsumexp"):
        """Robustness at t = 0: [..., N]."""
        position = jnp.asarray(trajectory)
        assignment = jnp.asarray(self.assignment, jnp.int32)
        if position.ndim < 3 or position.shape[-3] != assignment.shape[-1]:
            raise TraceError(f"a team's trajectories must have shape [..., "
                             f"{assignment.shape[-1]}, time, 2] (one per agent); got "
                             f"{tuple(position.shape)}")
        values = jnp.stack([member.robustness(position, temperature, operator)
                            for member in self.members], axis=-1)  # [..., N, members]
        assignment = jnp.broadcast_to(assignment, values.shape[:-1])
        return jnp.take_along_axis(values, assignment[..., None], axis=-1)[..., 0]


def compile_agents(spec: s.Spec, agent_specs: tuple[str, ...] | None = None
                   ) -> CompiledSpec | CompiledTeam:
    """The robustness functions that score each agent on its own spec: the file's one spec
    (agent_specs None), or, for a file with named specs, agent i's named agent_specs[i]."""
    if agent_specs is None:
        return compile_spec(spec)
    return CompiledTeam(tuple(CompiledSpec(formula) for formula in spec.formulas),
                        tuple(spec.names.index(name) for name in agent_specs))


def smooth_error_bound(formula: s.Formula) -> float:
    """B with |logsumexp-smooth - exact| <= B / temperature on traces free of infinities.

    Every logsumexp max or min of n values errs by at most log(n) / tau in one direction, and
    all operators are monotone and 1-Lipschitz, so errors add up along the formula; the smooth
    until recurrence spends two binary operators per window step.
    """
    match formula:
        case s.Constant() | s.Comparison():
            return 0.0
        case s.InRegion(region=region):
            return math.log(2) if isinstance(region, s.Box) else 0.0
        case s.Not(operand=operand):
            return smooth_error_bound(operand)
        case s.And(operands=operands) | s.Or(operands=operands):
            return math.log(len(operands)) + max(smooth_error_bound(op) for op in operands)
        case s.Implies(left=left, right=right):
            return math.log(2) + max(smooth_error_bound(left), smooth_error_bound(right))
        case s.Eventually(lower=lower, upper=upper, operand=operand) | \
                s.Always(lower=lower, upper=upper, operand=operand):
            if upper is None:
                return math.inf
            return math.log(upper - lower + 1) + smooth_error_bound(operand)
        case s.Until(lower=lower, upper=upper, left=left, right=right):
            if upper is None:
                return math.inf
            inner = max(smooth_error_bound(left), smooth_error_bound(right))
            steps = 2 * (upper - lower) * math.log(2)
            prefix = math.log(lower) + math.log(2) if lower > 0 else 0.0
            return inner + steps + prefix
    raise TypeError(f"not a formula: {formula!r}")
