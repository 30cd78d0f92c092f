"""The window's keyframe policy and the time-ordered release of smoothed states.

With ``keyframe_interval_s`` > 0 the window holds ``batch_size`` *keyframes*: the first state
and each state at least the interval after the previous keyframe (less half a frame period, so a
regular camera's keyframes are evenly spaced). Every frame still gets a state; a non-keyframe
state is marginalized once ``non_keyframe_lag`` newer states exist. So the window is the last
``non_keyframe_lag`` frames at full rate plus keyframes back to ``batch_size`` keyframes.

States leave the window out of time order under this policy (a non-keyframe leaves before the
keyframe older than it), so :class:`OrderedRelease` holds each leaving state until no older state
is left in the window: ``StepResult.marginalized`` (and hence ``trajectory.tum``) then lists every
state once, in time order, each with the estimate it had when it left the window.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import gtsam

from tagvio.estimator.keys import is_state_key
from tagvio.estimator.types import State
from tagvio.estimator.window import MarginalConditional, subset

__all__ = ["DeferredStates", "OrderedRelease", "WindowKeyframes"]

Slot = tuple[int, int]  # (state index, t_ns)


class WindowKeyframes:
    """Which states of the window are keyframes, and which non-keyframes leave now (the window's
    bookkeeping of ``keyframe_interval_s``; the visual frontend's keyframe thresholds are
    :class:`tagvio.frontend.keyframes.KeyframePolicy`).

    ``interval_s`` <= 0 turns the policy off: every state is a keyframe.
    """

    def __init__(self, interval_s: float, lag: int) -> None:
        self.interval_ns = round(interval_s * 1e9) if interval_s > 0 else 0
        self.lag = lag
        self._keyframes: set[int] = set()
        self._t_last: int | None = None

    @property
    def enabled(self) -> bool:
        return self.interval_ns > 0

    def reset(self) -> None:
        self._keyframes.clear()
        self._t_last = None

    def is_keyframe(self, index: int) -> bool:
        return not self.enabled or index in self._keyframes

    def mark(self, index: int, t_ns: int, slots: Sequence[Slot]) -> None:
        """Classify the new state ``(index, t_ns)``; ``slots``: the window before it enters."""
        if not self.enabled:
            return
        if slots:  # states that left the window are never asked about again: the set stays bounded
            self._keyframes = {i for i in self._keyframes if i >= slots[0][0]}
        if self._t_last is None:  # the first state (from the initialization) is a keyframe
            i0, t0 = slots[0] if slots else (index, t_ns)
            self._keyframes.add(i0)
            self._t_last = t0
            if i0 == index:
                return
        t_prev = slots[-1][1] if slots else self._t_last
        tol = 0.5 * (t_ns - t_prev)
        if t_ns - self._t_last + tol >= self.interval_ns:
            self._keyframes.add(index)
            self._t_last = t_ns

    def n_keyframes(self, slots: Iterable[Slot]) -> int:
        return sum(1 for s in slots if self.is_keyframe(s[0]))

    def leaving_non_keyframes(self, slots: Sequence[Slot], hold: Callable[[int], bool]) -> list[Slot]:
        """Non-keyframe slots with at least ``lag`` newer states, except those ``hold(index)``
        keeps (e.g. states that observe static parameters that are still settling)."""
        if not self.enabled:
            return []
        old = list(slots)[: max(len(slots) - self.lag, 0)]
        return [s for s in old if s[0] not in self._keyframes and not hold(s[0])]


class OrderedRelease:
    """Holds states that left the window until every older state has left too."""

    def __init__(self) -> None:
        self._held: list[State] = []

    def __len__(self) -> int:
        return len(self._held)

    def hold(self, states: Iterable[State]) -> None:
        self._held.extend(states)

    def release(self, oldest_in_window_ns: int | None) -> list[State]:
        """The held states older than the window's oldest state (all when the window is empty),
        in time order."""
        self._held.sort(key=lambda s: s.t_ns)
        if oldest_in_window_ns is None:
            out, self._held = self._held, []
            return out
        n = 0
        while n < len(self._held) and self._held[n].t_ns < oldest_in_window_ns:
            n += 1
        out, self._held = self._held[:n], self._held[n:]
        return out


@dataclass
class _Pending:
    provisional: State
    conditional: MarginalConditional


class DeferredStates:
    """Non-keyframe states that left the window, finalized by back-substitution.

    A non-keyframe leaves after ``non_keyframe_lag`` newer states, long before the keyframes
    around it: its estimate then misses the information the keyframes gather later. Eliminating
    it left the Gaussian conditional p(state | separator) (:class:`MarginalConditional`, the
    separator being the neighbouring states and static parameters); once every state of that
    separator has left the window too (with its estimate at leaving, or its own back-substituted
    one), the state's estimate is the conditional's mean at those values: the full smoother's
    back-substitution, linearized where the state left. Static parameters and map points enter at
    their current estimates. ``to_state`` turns the frontals' values into a :class:`State`.
    """

    def __init__(self, to_state: Callable[[State, gtsam.Values], State]) -> None:
        self._to_state = to_state
        self._pending: list[_Pending] = []  # in elimination order
        self._final = gtsam.Values()  # state variables that left the window, at their final value

    def __len__(self) -> int:
        return len(self._pending)

    @property
    def oldest_t_ns(self) -> int | None:
        return min((p.provisional.t_ns for p in self._pending), default=None)

    def add(self, provisional: State, conditional: MarginalConditional) -> None:
        self._pending.append(_Pending(provisional, conditional))

    def left_window(self, values: gtsam.Values, keys: Iterable[int]) -> None:
        """State variables ``keys`` leave the window at ``values`` (kept while a pending state's
        conditional needs them)."""
        needed = {k for p in self._pending for k in p.conditional.parents}
        keep = [k for k in keys if k in needed and not self._final.exists(k)]
        if keep:
            self._final.insert(subset(values, keep))

    def resolve(self, window: gtsam.Values, force: bool = False) -> list[State]:
        """The pending states whose separator has left the window (all of them with ``force``, the
        window's states then entering at their current estimates), in time order."""
        pending_frontals = {k for p in self._pending for k in p.conditional.frontals}
        done: list[State] = []
        progress = True
        while progress and self._pending:
            progress = False
            for p in reversed(list(self._pending)):
                sources: list[tuple[gtsam.Values, int]] = []
                for k in p.conditional.parents:
                    if self._final.exists(k):
                        sources.append((self._final, k))
                    elif k in pending_frontals:
                        break
                    elif window.exists(k) and (force or not is_state_key(k)):
                        sources.append((window, k))
                    elif window.exists(k):
                        break
                    else:  # gone without a final value (a map point marginalized since)
                        sources.append((p.conditional.linearization, k))
                if len(sources) < len(p.conditional.parents):
                    continue
                given = gtsam.Values()
                for src, k in sources:
                    given.insert(subset(src, [k]))
                vals = p.conditional.solve(given)
                done.append(self._to_state(p.provisional, vals))
                self._pending.remove(p)
                state_keys = [k for k in p.conditional.frontals if is_state_key(k)]
                pending_frontals -= set(p.conditional.frontals)
                self.left_window(vals, state_keys)
                progress = True
        needed = {k for p in self._pending for k in p.conditional.parents}
        for k in list(self._final.keys()):
            if k not in needed:
                self._final.erase(k)
        return sorted(done, key=lambda s: s.t_ns)
